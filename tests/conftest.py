"""Reference tests run in float64; the float32 path is exercised explicitly where noted."""

import atexit
import os
import shutil
import tempfile

import jax

jax.config.update("jax_enable_x64", True)
# two CPU devices, so the sharded sweep is tested against the single-device one
jax.config.update("jax_num_cpu_devices", 2)

# One persistent XLA compilation cache for the whole run, fresh each run: created by the first
# process that imports this file (pytest itself, or the xdist controller, whose workers inherit
# the variable), shared by the workers, by the command-line subprocesses (JADRC_CACHE_DIR) and
# by the notebook kernels (tests/test_notebooks.py), and removed when that process exits.
# Tests that build the same closed loop (same structure, same constants) then compile it once;
# the in-memory jit caches that some tests count are unaffected.
TEST_XLA_CACHE = os.environ.get("JADRC_TEST_XLA_CACHE")
if not TEST_XLA_CACHE:
    TEST_XLA_CACHE = tempfile.mkdtemp(prefix="jadrc-test-xla-")
    os.environ["JADRC_TEST_XLA_CACHE"] = TEST_XLA_CACHE
    atexit.register(shutil.rmtree, TEST_XLA_CACHE, ignore_errors=True)
os.environ["JADRC_CACHE_DIR"] = TEST_XLA_CACHE
jax.config.update("jax_compilation_cache_dir", TEST_XLA_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

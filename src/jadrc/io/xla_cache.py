"""Whole-file writes for JAX's persistent compilation cache.

JAX's file cache (``jax._src.lru_cache.LRUCache``) without a size cap writes an entry with one
``write_bytes`` and takes no lock: a second process or thread that finds the file while it is
being written reads a truncated executable, and deserializing it crashes the interpreter
(seen: a segmentation fault in ``compilation_cache.get_executable_and_time`` while two test
workers shared one cache; the tuner compiles its L-BFGS step in a thread beside the main one).
:func:`atomic_writes` makes each new entry appear whole: written to a temporary file in the
same directory, then renamed onto its name (``os.replace`` is atomic on one filesystem). A
reader sees no entry (and compiles) or the complete one. With JAX's size cap (eviction on) the
cache takes its own file lock and is left as it is.
"""

from __future__ import annotations

import math
import os
import threading
from pathlib import Path

__all__ = ["atomic_writes", "cache_dir", "enable_cache", "serialize_compiles"]

_done = False
_serialized = False
_lock = threading.Lock()
#: held while XLA compiles a program or loads one from the persistent cache (see
#: :func:`serialize_compiles`)
COMPILE_LOCK = threading.RLock()


def serialize_compiles() -> bool:
    """Let one thread of this process at a time compile or load (deserialize) an XLA program;
    running compiled programs stays concurrent (idempotent; called before jadrc starts a thread
    that does JAX work: the tuner's L-BFGS compile and its baselines).  Two fresh-clone CI runs
    crashed a test worker (a segmentation fault) while a thread compiled the L-BFGS step and the
    main thread loaded another program from the cache; whole-file cache writes
    (:func:`atomic_writes`) did not stop it, and XLA's CPU client does not document concurrent
    compilation and deserialization as safe.  Returns whether JAX's private compile entry point
    was found and wrapped (False: JAX as it ships)."""
    global _serialized
    with _lock:
        if _serialized:
            return True
        try:
            from jax._src import compiler
        except ImportError:
            return False
        original = getattr(compiler, "compile_or_get_cached", None)
        if original is None:
            return False

        def compile_or_get_cached(*args, **kwargs):
            with COMPILE_LOCK:
                return original(*args, **kwargs)

        compile_or_get_cached.__wrapped__ = original
        compiler.compile_or_get_cached = compile_or_get_cached
        _serialized = True
        return True


def atomic_writes() -> bool:
    """Make the cache's new entries appear whole (idempotent). Returns whether the cache class
    was found and patched (False with a JAX whose private cache class has moved: the cache then
    behaves as JAX ships it)."""
    global _done
    with _lock:
        if _done:
            return True
        try:
            from jax._src import lru_cache
        except ImportError:
            return False
        cls = getattr(lru_cache, "LRUCache", None)
        original = getattr(cls, "put", None)
        suffix = getattr(lru_cache, "_CACHE_SUFFIX", None)
        if original is None or suffix is None:
            return False

        def put(self, key: str, value: bytes) -> None:
            if getattr(self, "eviction_enabled", True) or not key:
                return original(self, key, value)  # locked by JAX itself (or its error)
            path = self.path / f"{key}{suffix}"
            if path.exists():
                return None
            tmp = self.path / f".{key}.{os.getpid()}.{threading.get_ident()}.tmp"
            try:
                tmp.write_bytes(value)
                os.replace(tmp, path)
            finally:
                if tmp.exists():
                    tmp.unlink()
            return None

        cls.put = put
        _done = True
        return True


def cache_dir() -> Path:
    """Where the command line keeps its caches: ``$JADRC_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/jadrc/xla`` (default ``~/.cache/jadrc/xla``)."""
    if os.environ.get("JADRC_CACHE_DIR"):
        return Path(os.environ["JADRC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jadrc" / "xla"


def enable_cache(path=None, *, min_compile_s: float = 0.0) -> Path | None:
    """Keep compiled programs on disk from now on, as every ``jadrc`` command does: JAX's
    persistent compilation cache under ``path`` (default :func:`cache_dir`, the command line's
    own, so Python and the command line share it) and the tuner's, the gyro rate tuner's and
    the sweep's traced programs beside it in ``programs/`` (:mod:`jadrc.io.programs`). A
    second run of the same problem, in this process or another, then loads its programs
    instead of tracing and compiling them again (without it, every ``autotune`` call does).
    ``min_compile_s``: the least compile time, in seconds, of a program JAX keeps (0: every
    one).  Entries are written whole (:func:`atomic_writes`), so processes and threads share
    the directory; nothing is evicted (delete the directory to reclaim space).  Returns the
    directory, or ``None`` where it cannot be created or written (the runs are then only
    slower).  Call it before the first jitted call of the session: JAX reads the setting when
    it first compiles."""
    min_s = float(min_compile_s)
    if not 0.0 <= min_s < math.inf:
        raise ValueError(f"min_compile_s must be a number of seconds >= 0, got {min_compile_s!r}")
    path = cache_dir() if path is None else Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK):
            return None
    except OSError:
        return None
    import jax

    from . import programs

    atomic_writes()
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_s)
    programs.enable(path / "programs")
    return path

"""Reference tests run in float64; the float32 path is exercised explicitly where noted."""

import atexit
import os
import shutil
import tempfile

# The suite is dominated by XLA's compilation of small closed loops (a simulation compiles in
# about 1 s and runs in milliseconds at the tests' sizes): LLVM's optimization passes are
# skipped for the tests' own programs, in this process and in the subprocesses and notebook
# kernels that inherit the variable (measured: 10-25 % less time per test on 2 cores; results
# are IEEE arithmetic either way).  Set before JAX creates its CPU client.
os.environ["XLA_FLAGS"] = " ".join(
    [os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0"]).strip()

import jax  # noqa: E402

from jadrc.cli.main import compilation_cache  # noqa: E402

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
compilation_cache()  # as the command line sets it up (its threshold too)

# The tests that took 17 s or more in a 2-worker run (CI, 2 cores), slowest first.  They are
# collected first.  pytest-xdist hands out whole files (--dist loadfile, pyproject.toml) in the
# order their first test appears, so the files holding these tests start first and the short
# files fill the end of the run (longest-first scheduling); the order changes nothing else.
HEAVY = [
    "test_notebooks.py::test_notebook_executes",
    "test_scenarios.py::test_autotune_and_simulate_write_each_scenario",
    "test_tuning.py::test_diverging_start_is_rescued_without_nan",
    "test_readme.py::test_python_tuning_page_runs",
    "test_python_api.py::test_python_call_equals_the_spec_path_on_a_process_model",
    "test_edges_cli.py::test_interrupted_autotune_never_overwrites_a_complete_result",
    "test_theory.py::test_diffrax_fixed_step_gradient_and_divergence",
    "test_features.py::test_options_in_autotune_and_sweep",
    "test_tuning.py::test_same_seed_same_result",
    "test_identify_process.py::test_autotune_from_step_cli",
    "test_sweep.py::test_two_process_distributed_sweep_equals_single_process",
    "test_tuning.py::test_cvar_tuning_lowers_cvar_over_the_batch",
    "test_gyro.py::test_gradients_forward_reverse_checkpoint_fd",
    "test_edges_cli.py::test_out_and_sizes_are_checked_before_the_work",
    "test_edges_cli.py::test_identify_rejects_poor_fits_and_bad_files_clearly",
    "test_edges_cli.py::test_sweep_refuses_values_its_keys_forbid_and_huge_sizes",
    "test_ddc.py::test_ddc_autotune_and_sweep_per_loop_parameters",
    "test_theory.py::test_diffrax_sde_measurement_and_process_noise",
    "test_sweep_fast.py::test_fast_path_equals_general_path",
    "test_robustness.py::test_robustness_constraints_are_enforced_or_reported",
    "test_edges_cli.py::test_autotune_where_every_run_diverges_fails_with_a_hint",
    "test_robustness.py::test_an_infeasible_constraint_exits_4_naming_it",
    "test_robustness.py::test_slsqp_takes_binding_constraints_in_fewer_simulations_than_the_"
    "penalty",
    "test_validation_cli.py::test_cli_persistent_compilation_cache",
    "test_sweep.py::test_sharded_and_chunked_equal_plain_vmap_and_loop",
    "test_gyro.py::test_autotune_cli_rate_spec",
    "test_process_pid.py::test_autotune_reports_simc_and_tuned_pid_references",
    "test_gyro.py::test_diverged_run_errors_are_worst_and_gradients_finite",
    "test_tuning.py::test_lands_on_closed_form_optimum",
    "test_ddc.py::test_sims_write_their_arrays",
    "test_sims.py::test_eso_model_info_figs_1_2",
    "test_gyro.py::test_mems_page_block_runs_and_documents_the_rate_spec",
    "test_transforms.py::test_gradient_wrt_plant_parameter_and_checkpoint_equivalence",
    "test_features.py::test_incremental_and_tf_forms_equal_positional_with_limits_and_noise",
    "test_tuning.py::test_noise_measure_is_the_mean_over_fixed_noise_keys",
]


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY)}

    def key(item):
        name = item.nodeid.split("[")[0].removeprefix("tests/")
        return rank.get(name, len(HEAVY))

    items.sort(key=key)  # stable: the rest keep their collection order

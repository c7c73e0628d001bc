"""Work done in threads while autotune's gradient run runs: the baselines and their head start
(jadrc.tune.baselines.Ahead: the same numbers as computed after it, its points really served,
errors and Ctrl-C), the L-BFGS step compiled ahead, kept programs loaded once."""

import importlib
import threading
import time
from functools import partial

import jax
import numpy as np
import pytest

from jadrc.config.spec import parse_spec
from jadrc.io import programs
from jadrc.tune import Problem, autotune
from jadrc.tune import baselines as bl

autotune_module = importlib.import_module("jadrc.tune.autotune")  # (the name is the function)


def _data(iterations=4):
    """The integrator loop of test_programs (0.5 s at 100 Hz), every baseline on, 4-row blocks."""
    return {
        "plant": {"type": "lti", "num": [2.0], "den": [1.0, 0.0]},
        "controller": {"order": 1, "b0": 2.0, "wc": 3.0, "wo": 15.0, "dt": 0.01},
        "scenario": {"t_final": 0.5, "reference": {"type": "step", "t0": 0.0}},
        "tune": {"params": ["wc", "wo"], "bounds": {"wc": [1.0, 30.0], "wo": [3.0, 150.0]},
                 "iterations": iterations, "optimizer": "lbfgs",
                 "cost": {"tracking": "ise", "effort_weight": 1e-3, "noise_weight": 0.0},
                 "baselines": {"rule_grid": 4, "rule_k": [3.0, 5.0],
                               "hand": {"wc": 4.0, "wo": 20.0}}},
    }


def test_autotune_with_the_head_start_equals_the_sequential_run(monkeypatch):
    """Every baseline entry and every evaluated point, in the same order, bit for bit."""
    a = autotune(parse_spec(_data()))
    monkeypatch.setattr(autotune_module, "Ahead", lambda *args, **kw: None)
    b = autotune(parse_spec(_data()))  # run_baselines computes them all after the run
    assert set(a.baselines) == {"initial", "hand_tuned", "rule_wo_3wc", "rule_wo_5wc",
                                "random_search", "nelder_mead", "cmaes"}
    assert a.baselines == b.baselines
    assert a.evaluated == b.evaluated
    assert a.final == b.final and a.history == b.history and a.simulations == b.simulations


def test_head_start_serves_random_blocks_and_nelder_mead_points(monkeypatch):
    """With the count fixed at 9, the thread simulates random search's 2 full 4-row blocks and
    runs Nelder-Mead to its end; the real baselines then simulate only the partial last block,
    and give what a run without the head start gives."""
    data = _data()
    # CMA-ES runs after the gradient run (no head start): left out of the count of real calls
    data["tune"]["baselines"]["cmaes"] = False
    p = Problem(parse_spec(data))
    assert p.block == 4
    ahead = bl.Ahead(p, np.random.default_rng(5), lambda: 9)
    ahead.thread.join(timeout=300)  # Nelder-Mead converges or reaches its iteration cap
    assert not ahead.thread.is_alive()
    assert ahead.error is None and len(ahead.blocks) == 2 and len(ahead.points) > 9
    calls = []
    orig = p._values
    monkeypatch.setattr(p, "_values", lambda Z, n=None: calls.append(n) or orig(Z, n))
    got = bl.run_baselines(p, np.random.default_rng(5), n_evals=9, evaluated=[], ahead=ahead)
    assert calls == [1]  # the random search's last block (one real row); nothing else
    monkeypatch.setattr(p, "_values", orig)
    want = bl.run_baselines(p, np.random.default_rng(5), n_evals=9, evaluated=[])
    assert got == want
    assert got["random_search"]["simulations"] == 9 * p.sims_per_eval


def test_value_batch_memo_keeps_full_blocks_only():
    p = Problem(parse_spec(_data()))
    Z = np.stack([p.project(np.log([3.0 + i, 15.0 + 2 * i])) for i in range(6)])
    memo = {}
    J, aux = p.value_batch(Z, memo=memo)
    assert len(memo) == 1  # rows 0-3; rows 4-5 are a padded block
    J2, _ = p.value_batch(Z, memo=memo)
    J0, _ = p.value_batch(Z)
    np.testing.assert_array_equal(J, J0)
    np.testing.assert_array_equal(J2, J0)


def test_a_failure_in_the_thread_is_raised_by_join(monkeypatch):
    p = Problem(parse_spec(_data()))

    def broken(*a, **kw):
        raise ValueError("broken batch")

    monkeypatch.setattr(p, "value_batch", broken)
    ahead = bl.Ahead(p, np.random.default_rng(0), lambda: 1)
    with pytest.raises(ValueError, match="broken batch"):
        ahead.join()


def test_abort_stops_the_thread_between_evaluations(monkeypatch):
    p = Problem(parse_spec(_data()))
    orig = p.value
    started = threading.Event()

    def slow(z):
        started.set()
        time.sleep(0.05)
        return orig(z)

    monkeypatch.setattr(p, "value", slow)
    ahead = bl.Ahead(p, np.random.default_rng(0), lambda: 10**6)
    assert started.wait(60)
    t0 = time.perf_counter()
    ahead.join(abort=True)
    assert not ahead.thread.is_alive() and ahead.error is None
    assert time.perf_counter() - t0 < 30  # not the whole of Nelder-Mead's run


def test_threads_that_first_call_a_kept_program_together_export_it_once(tmp_path,
                                                                         monkeypatch):
    old = programs.enable(tmp_path / "programs")
    try:
        p = Problem(parse_spec(_data()))
        calls = []
        orig = programs.Program._load_or_export

        def slow(self, *a):
            calls.append(self.name)
            time.sleep(0.2)
            return orig(self, *a)

        monkeypatch.setattr(programs.Program, "_load_or_export", slow)
        z = p.project(p.z0)
        out = [None, None]
        go = threading.Barrier(2)

        def call(i):
            go.wait()
            out[i] = p._values(z[None])[0]

        ts = [threading.Thread(target=call, args=(i,)) for i in range(2)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        assert calls == ["value_batch"]
        np.testing.assert_array_equal(out[0], out[1])
    finally:
        programs.enable(old)


def test_lbfgs_step_prepared_in_a_thread_is_compiled_once_with_the_same_steps():
    """prepare() compiles the step ahead (the jit itself then never compiles) and the
    iterations equal those of the step compiled at its first call."""
    data = _data()
    data["tune"]["baselines"] = {"random_search": False, "nelder_mead": False,
                                 "cmaes": False}

    def iterate(prepared):
        p = Problem(parse_spec(data))
        z, state, out = p.project(p.z0), None, []
        if prepared:
            p.prepare_lbfgs(z)
        for _ in range(3):
            J, _, g, z, state, _, _ = p.lbfgs_step(z, state)
            z = p.project(z)
            out.append((J, g.tolist(), z.tolist()))
        return p, out

    p1, a = iterate(True)
    p0, b = iterate(False)
    assert a == b
    assert isinstance(p1._lbfgs._compiled, jax.stages.Compiled)
    assert p1._lbfgs.step._cache_size() == 0 and p0._lbfgs.step._cache_size() == 1


def test_background_runs_once_in_the_baselines_thread_with_the_problem():
    seen = []
    res = autotune(parse_spec(_data()),
                   background=lambda p: seen.append((p, threading.current_thread().name)))
    assert seen == [(res.problem, "jadrc-baselines")]
    seen.clear()
    autotune(parse_spec(_data()), baselines=False, background=lambda p: seen.append(p))
    assert seen == []  # no baselines thread, nothing run in the background


_COMPILES = {"on": False, "n": 0}
jax.monitoring.register_event_duration_secs_listener(
    lambda ev, d, **kw: _COMPILES.__setitem__("n", _COMPILES["n"] + 1)
    if _COMPILES["on"] and ev == "/jax/core/compile/backend_compile_duration" else None)


def test_warm_up_compiles_the_figures_simulation_and_leaves_them_unchanged(tmp_path):
    """After warm_up, write_tuning's response runs (other parameter values) compile nothing,
    and the files it writes are those of a run without it."""
    from jadrc.tune.outputs import warm_up, write_tuning

    spec = parse_spec(_data())
    res = autotune(spec, background=partial(warm_up, spec))
    _COMPILES.update(on=True, n=0)
    try:
        write_tuning(tmp_path / "a", spec, res, res.problem)
    finally:
        _COMPILES["on"] = False
    assert _COMPILES["n"] == 0
    write_tuning(tmp_path / "b", spec, res, res.problem)
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert {"responses.png", "loss.png", "result.json"} <= set(names)
    for n in names:
        assert (tmp_path / "a" / n).read_bytes() == (tmp_path / "b" / n).read_bytes(), n


def test_an_error_in_the_outputs_thread_reaches_the_caller(tmp_path, monkeypatch):
    """write_tuning simulates the figures' runs in a thread while it draws: a failure there is
    raised by write_tuning itself (nothing is drawn from missing runs)."""
    from jadrc.tune import outputs

    spec = parse_spec(_data())
    res = autotune(spec, baselines=False)

    def broken(*a, **kw):
        raise RuntimeError("simulation failed")

    monkeypatch.setattr(outputs, "simulate", broken)
    with pytest.raises(RuntimeError, match="simulation failed"):
        outputs.write_tuning(tmp_path, spec, res, res.problem)
    assert (tmp_path / "result.json").exists() and not (tmp_path / "responses.png").exists()

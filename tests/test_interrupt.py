"""A Ctrl-C that Python drops (delivered inside a garbage-collector callback, reported as
"Exception ignored") still stops the command: the fresh-clone CI once saw an interrupted autotune
run all its iterations and exit 0."""

import gc
import json
import os
import signal

import pytest

from jadrc.io.interrupt import check, requested, sigint_remembered
from jadrc.io.progress import Progress

SPEC = """
[plant]
type = "nonlinear37"
[controller]
order = 2
b0 = 1.0
wc = 4.5
wo = 20.0
dt = 0.001
[scenario]
t_final = 1.0
[scenario.reference]
type = "step"
t0 = 0.2
[tune]
params = ["wc", "wo"]
optimizer = "adam"
iterations = 6
patience = 6
min_delta = 0.0
[tune.bounds]
wc = [1.0, 20.0]
wo = [5.0, 200.0]
"""


def _dropped_sigint():
    """SIGINT to this process while a garbage-collector callback runs: the KeyboardInterrupt that
    the handler raises there never reaches the caller."""
    fired = []

    def cb(phase, info):
        if phase == "start" and not fired:
            fired.append(1)
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(10_000):  # the Python-level handler runs between these bytecodes
                pass

    gc.callbacks.append(cb)
    try:
        gc.collect()
    finally:
        gc.callbacks.remove(cb)
    assert fired


@pytest.fixture
def default_sigint():
    prev = signal.signal(signal.SIGINT, signal.default_int_handler)  # a test runner may ignore it
    yield
    signal.signal(signal.SIGINT, prev)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_dropped_ctrl_c_stops_the_next_progress_update(default_sigint):
    bar = Progress("x", False)
    _dropped_sigint()  # Python's own handler: the interrupt is lost (what this module fixes)
    bar.update(1, 10)
    with sigint_remembered():
        assert not requested()
        bar.update(1, 10)
        _dropped_sigint()
        assert requested()
        with pytest.raises(KeyboardInterrupt):
            bar.update(2, 10)
        with pytest.raises(KeyboardInterrupt):  # and every later check: the user asked to stop
            check()
        with pytest.raises(KeyboardInterrupt):  # a SIGINT that is not dropped raises at once
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(10_000):
                pass
    assert not requested()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    check()  # outside the context nothing is remembered
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a process that ignores SIGINT keeps ignoring it
    with sigint_remembered():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_autotune_stops_at_the_first_iteration_after_a_dropped_ctrl_c(tmp_path, monkeypatch,
                                                                      default_sigint):
    from jadrc.cli import main
    from jadrc.tune import optimize

    record = optimize.Tracker.record
    calls = []

    def record_after_a_dropped_interrupt(self, *a):
        calls.append(1)
        if len(calls) == 1:
            _dropped_sigint()
        return record(self, *a)

    monkeypatch.setattr(optimize.Tracker, "record", record_after_a_dropped_interrupt)
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    out = tmp_path / "o"
    rc = main(["autotune", str(spec), "--out", str(out), "--no-baselines", "--no-figures",
                "--quiet"])
    assert rc == 130
    assert len(calls) == 1  # the 6 iterations stopped at the first
    res = json.loads((out / "result.json").read_text())
    assert res["interrupted"] is True and len(res["history"]) == 1
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored

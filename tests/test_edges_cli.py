"""Issue 17 at the command line: every case runs the real command in a subprocess (but the
dropped Ctrl-C, which needs the signal delivered at a chosen point: in-process)."""

import gc
import json
import os
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

from jadrc.io.interrupt import check, requested, sigint_remembered
from jadrc.io.progress import Progress

SPEC = """
[plant]
type = "nonlinear37"
[controller]
order = 2
b0 = {b0}
wc = 4.5
wo = 20.0
dt = 0.001
[scenario]
t_final = {t_final}
[scenario.reference]
type = "step"
t0 = 0.2
[scenario.noise]
std = 0.001
"""

TUNE = """
[tune]
params = ["wc", "wo"]
iterations = {iterations}
[tune.bounds]
wc = [1.0, 20.0]
wo = [5.0, 200.0]
"""


def _cli(args, cwd, **kw):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "jadrc.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600, **kw)


def _spec(tmp_path, name="s.toml", b0=1.0, t_final=1.5, extra=""):
    p = tmp_path / name
    p.write_text(SPEC.format(b0=b0, t_final=t_final) + extra)
    return p


def _strict(path):
    def bad(token):
        raise AssertionError(f"{path.name}: non-JSON token {token}")

    return json.loads(path.read_text(), parse_constant=bad)


def test_simulate_diverged_scores_worse_strict_json_umask_and_stale_outputs(tmp_path):
    out = tmp_path / "out"
    bad = _cli(["simulate", str(_spec(tmp_path, "bad.toml", b0=-1.0)), "--out", str(out)],
               tmp_path)
    assert bad.returncode == 3, bad.stderr
    assert "DIVERGED" in bad.stderr and "Traceback" not in bad.stderr
    m_bad = _strict(out / "metrics.json")["metrics"]
    assert (out / "response.png").is_file()
    # the healthy run replaces it; without figures, the stale figures are removed and said so
    ok = _cli(["simulate", str(_spec(tmp_path, b0=1.0, extra=TUNE.format(iterations=5)
                                      .replace("wc = [1.0, 20.0]", "wc = [10.0, 20.0]"))),
               "--out", str(out), "--no-figures"], tmp_path)
    assert ok.returncode == 0, ok.stderr  # a broken [tune] (init outside bounds) is ignored
    assert "replaced the earlier" in ok.stderr and "response.png" in ok.stderr
    assert not (out / "response.png").exists() and not (out / "estimation_errors.png").exists()
    m_ok = _strict(out / "metrics.json")["metrics"]
    assert m_ok["t_diverged"] is None and m_bad["t_diverged"] > 0
    for k in ("ise", "iae", "itae", "max_abs_error", "final_error", "settling_time"):
        assert m_bad[k][0] > m_ok[k][0], k
    mode = stat.S_IMODE((out / "metrics.json").stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask


def test_out_and_sizes_are_checked_before_the_work(tmp_path):
    spec = _spec(tmp_path)
    afile = tmp_path / "afile"
    afile.write_text("x")
    for out, msg in ((afile, "is a file"), (afile / "sub", "cannot write")):
        for cmd in ("simulate", "autotune"):
            args = [cmd, str(spec if cmd == "simulate" else _spec(
                tmp_path, "t.toml", extra=TUNE.format(iterations=1))), "--out", str(out)]
            t0 = time.perf_counter()
            p = _cli(args, tmp_path)
            assert p.returncode == 2, (cmd, p.stderr)
            assert msg in p.stderr and "Traceback" not in p.stderr, p.stderr
            assert time.perf_counter() - t0 < 120  # refused before any compilation
    huge = _spec(tmp_path, "huge.toml", t_final=1e9, extra=TUNE.format(iterations=1))
    for cmd in ("simulate", "autotune"):
        p = _cli([cmd, str(huge), "--out", str(tmp_path / "o")], tmp_path)
        assert p.returncode == 2 and "scenario.t_final" in p.stderr, p.stderr
        assert "samples" in p.stderr and "Traceback" not in p.stderr
    p = _cli(["autotune", str(_spec(tmp_path, "t.toml", extra=TUNE.format(iterations=1))),
              "--iterations", "0", "--out", str(tmp_path / "o")], tmp_path)
    assert p.returncode == 2 and "--iterations: must be an integer >= 1" in p.stderr, p.stderr


def test_autotune_where_every_run_diverges_fails_with_a_hint(tmp_path):
    spec = _spec(tmp_path, b0=-1.0, extra=TUNE.format(iterations=2))
    p = _cli(["autotune", str(spec), "--out", str(tmp_path / "o"), "--no-baselines",
              "--no-figures", "--quiet"], tmp_path)
    assert p.returncode == 4, p.stderr
    assert "every run" in p.stderr and "sign of b0" in p.stderr and "-1" in p.stderr
    report = (tmp_path / "o" / "report.md").read_text()
    assert "NO USABLE TUNING" in report and "inf" not in report.split("Final objective")[1]
    res = _strict(tmp_path / "o" / "result.json")
    assert res["final"]["diverged_runs"] == 1


def _adam_spec(tmp_path, iterations):
    """Adam that cannot stop early (patience at least the iteration count, any improvement
    counts)."""
    return _spec(tmp_path, extra=TUNE.format(iterations=iterations).replace(
        "[tune.bounds]", f'optimizer = "adam"\npatience = {max(iterations, 200)}\n'
        'min_delta = 0.0\n[tune.bounds]'))


def test_interrupted_autotune_never_overwrites_a_complete_result(tmp_path):
    # Adam that cannot stop early (patience = the iteration count, any improvement counts): the
    # interrupted run is still iterating when the signal comes, however fast the machine (the
    # default L-BFGS may converge within the second the test waits after its first progress line)
    spec = _adam_spec(tmp_path, iterations=1)
    out = tmp_path / "o"
    first = _cli(["autotune", str(spec), "--out", str(out), "--no-baselines", "--no-figures",
                  "--quiet"], tmp_path)
    assert first.returncode == 0, first.stderr
    complete = (out / "result.json").read_bytes()
    assert not _strict(out / "result.json")["interrupted"]
    env = dict(os.environ, JAX_PLATFORMS="cpu")

    # the child installs Python's own SIGINT handler (a pytest worker may ignore SIGINT, and
    # the child would inherit that); no preexec_fn: forking a multithreaded JAX process and
    # running Python before exec can deadlock
    boot = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler);"
            " sys.argv = ['jadrc'] + sys.argv[1:]; runpy.run_module('jadrc.cli', "
            "run_name='__main__')")

    def interrupt(wait_for):
        proc = subprocess.Popen(
            [sys.executable, "-c", boot, "autotune", str(spec), "--out", str(out),
             "--iterations", "200"], cwd=tmp_path,
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while True:  # the start line (spec parsed), or a progress line (iterating)
            line = proc.stderr.readline()
            assert line, "the command ended before the interrupt"
            if wait_for in line:
                break
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        stdout, err = proc.communicate(timeout=300)
        assert proc.returncode == 130, err
        assert (out / "result.json").read_bytes() == complete  # never overwritten
        return stdout

    interrupt("Ctrl-C stops")  # during the first compilation (the case of the issue)
    for p in out.glob("*.interrupted.*"):
        p.unlink()
    stdout = interrupt("autotune [")  # during the iterations: the best so far, kept beside
    assert "the complete earlier result is kept" in stdout
    side = _strict(out / "result.interrupted.json")
    assert side["interrupted"] is True and side["history"]
    assert "inf" not in (out / "report.interrupted.md").read_text()
    assert (out / "responses.interrupted.png").is_file()


# -- a Ctrl-C that Python drops (delivered inside a garbage-collector callback, reported as
# "Exception ignored") still stops the command: the fresh-clone CI once saw an interrupted
# autotune run all its 200 iterations and exit 0 (jadrc.io.interrupt)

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
    spec = _adam_spec(tmp_path, iterations=6)
    out = tmp_path / "o"
    rc = main(["autotune", str(spec), "--out", str(out), "--no-baselines", "--no-figures",
                "--quiet"])
    assert rc == 130
    assert len(calls) == 1  # the 6 iterations stopped at the first
    res = json.loads((out / "result.json").read_text())
    assert res["interrupted"] is True and len(res["history"]) == 1
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


STEP = "t,u,y\n" + "".join(
    f"{0.01 * k:.2f},{1.0 if k >= 10 else 0.0},"
    f"{(1 - np.exp(-(0.01 * k - 0.1) / 0.2)) * 2.0 if k >= 10 else 0.0:.6f}\n"
    for k in range(300))


def test_identify_rejects_poor_fits_and_bad_files_clearly(tmp_path):
    rng = np.random.default_rng(0)
    noise = tmp_path / "noise.csv"
    noise.write_text("t,u,y\n" + "".join(
        f"{0.01 * k:.2f},{1.0 if k >= 10 else 0.0},{rng.standard_normal():.6f}\n"
        for k in range(300)))
    p = _cli(["identify", str(noise), "--order", "1", "--out", str(tmp_path / "o")], tmp_path)
    assert p.returncode == 4, (p.stdout, p.stderr)
    assert "POOR FIT" in p.stderr and not (tmp_path / "o" / "identify.json").exists()
    p = _cli(["identify", str(noise), "--order", "1", "--accept-poor-fit", "--out",
              str(tmp_path / "o"), "--no-figures"], tmp_path)
    assert p.returncode == 0 and "POOR FIT" in p.stderr
    assert _strict(tmp_path / "o" / "identify.json")["poor_fit"] is True
    cases = {"empty.csv": ("", "empty"),
             "text.csv": ("t,u,y\n0,0,0\n0.01,1,abc\n", "row 3, column 'y'"),
             "header.csv": ("t,u,y\n", "no samples"),
             "cols.csv": ("time;input;y\n0;0;0\n", "missing column(s) u")}
    for name, (text, msg) in cases.items():
        (tmp_path / name).write_text(text)
        p = _cli(["identify", str(tmp_path / name)], tmp_path)
        assert p.returncode == 2 and msg in p.stderr and "Traceback" not in p.stderr, \
            (name, p.stderr)
    semi = tmp_path / "semi.csv"
    semi.write_text(STEP.replace(",", ";"))
    p = _cli(["identify", str(semi), "--order", "1", "--no-delay"], tmp_path)
    assert p.returncode == 0, p.stderr
    assert "K = 2" in p.stdout


def test_sweep_refuses_values_its_keys_forbid_and_huge_sizes(tmp_path):
    spec = _spec(tmp_path, extra='[sweep.grid]\n"controller.wo" = {values = [-20.0, 20.0]}\n')
    p = _cli(["sweep", str(spec), "--out", str(tmp_path / "o")], tmp_path)
    assert p.returncode == 2, p.stderr
    assert "sweep.grid.controller.wo: the value -20 is not allowed" in p.stderr
    spec = _spec(tmp_path, extra='[sweep]\nsamples = 100\n[sweep.random]\n'
                 '"plant.b" = {dist = "normal", mean = 1.0, std = 1.0}\n'
                 '[tune]\nparams = ["wc"]\n[tune.init]\nwc = 1e6\n')  # [tune] is ignored
    p = _cli(["sweep", str(spec), "--out", str(tmp_path / "o"), "--quiet"], tmp_path)
    assert p.returncode == 0, p.stderr  # the plant's b may take any sign
    spec = _spec(tmp_path, t_final=1e9, extra='[sweep.grid]\n"controller.wo" = '
                 '{values = [10.0, 20.0]}\n')
    p = _cli(["sweep", str(spec), "--out", str(tmp_path / "o")], tmp_path)
    assert p.returncode == 2 and "scenario.t_final" in p.stderr, p.stderr
    spec = _spec(tmp_path, extra='[sweep.grid]\n"controller.wo" = {linear = [10.0, 20.0, '
                 '100000]}\n"controller.wc" = {linear = [1.0, 5.0, 100000]}\n')
    p = _cli(["sweep", str(spec), "--out", str(tmp_path / "o")], tmp_path)
    assert p.returncode == 2 and "of memory but" in p.stderr, p.stderr
    assert "fewer variations" in p.stderr

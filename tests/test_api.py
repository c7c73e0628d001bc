"""The public API as a user reaches it: after ``import jadrc`` alone, the subpackages the README
names are attributes (imported on first use), and every ``jadrc.*`` name the README and the
documentation pages write resolves."""

import re
import subprocess
import sys

from _docs import pages

# a fresh interpreter: nothing imported before ``import jadrc`` (the suite imports everything)
PROBE = r"""
import sys
import jadrc
eager = sorted(m for m in ("jadrc.tune", "jadrc.sweep", "jadrc.config", "jadrc.export")
               if m in sys.modules)
print("eager", eager)
import importlib
names = sys.argv[1:]
bad = []
for n in names:
    parts = n.split(".")
    obj = jadrc
    try:
        for i, p in enumerate(parts[1:], 1):
            try:
                obj = getattr(obj, p)
            except AttributeError:  # a module its package does not import: import it
                obj = importlib.import_module(".".join(parts[: i + 1]))
    except Exception as e:
        bad.append(f"{n}: {type(e).__name__}: {e}")
print("bad", bad)
print("calls", callable(jadrc.tune.autotune), callable(jadrc.config.load_spec),
      callable(jadrc.sweep.run_sweep), jadrc.PID is jadrc.control.PID,
      hasattr(jadrc.export, "load_checked"))
"""


def test_import_jadrc_reaches_every_name_the_docs_use():
    text = "\n".join(p.read_text() for p in pages())
    names = sorted({n for n in re.findall(r"\bjadrc(?:\.[A-Za-z_][A-Za-z0-9_]*)+", text)
                    if n != "jadrc.controller"})  # jadrc.controller/1: a schema id
    assert len(names) > 20
    p = subprocess.run([sys.executable, "-c", PROBE, *names], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    out = dict(line.split(" ", 1) for line in p.stdout.splitlines())
    assert out["eager"] == "[]"  # the heavy subpackages wait for their first use
    assert out["bad"] == "[]", out["bad"]
    assert out["calls"] == "True True True True True"  # the README's Python calls


def test_an_unknown_attribute_is_a_clear_error():
    import jadrc

    try:
        jadrc.tunes  # noqa: B018
    except AttributeError as e:
        assert "no attribute 'tunes'" in str(e)
    else:
        raise AssertionError("jadrc.tunes resolved")
    assert {"tune", "sweep", "config", "export"} <= set(dir(jadrc))


def test_the_robustness_module_is_a_module_and_its_old_call_is_deprecated():
    """``import jadrc.analysis.robustness`` gives the module (it gave the function of that
    name); calling the module, or the old function, still works with a DeprecationWarning."""
    import importlib
    import types
    import warnings

    import jadrc
    import jadrc.analysis.robustness as m
    from jadrc.plants import LTIPlant

    assert isinstance(m, types.ModuleType) and m is importlib.import_module(m.__name__)
    assert jadrc.analysis.robustness is m and callable(m.robustness_report)
    assert jadrc.analysis.robustness_report is m.robustness_report
    ctrl = jadrc.LADRC(1, 1.0, 2.0, 10.0, dt=0.01)
    plant = LTIPlant.from_tf([1.0], [1.0, 1.0])
    new = m.robustness_report(ctrl, plant)
    for old in (jadrc.analysis.robustness, m.robustness):
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            got = old(ctrl, plant)
        assert got == new
        assert [x.category for x in w] == [DeprecationWarning]
        assert "robustness_report" in str(w[0].message)


def test_tune_result_controller_takes_a_reference_point_from_its_own_problem():
    """A PID reference's point is built by the PID's problem (not the ADRC's); a result read
    back without a problem says what to use instead."""
    from types import SimpleNamespace

    import numpy as np
    import pytest

    from jadrc.tune.result import TuneResult

    def problem(kind):
        return SimpleNamespace(z_of=lambda p: np.log([p[k] for k in sorted(p)]),
                               controller=lambda theta: (kind, np.round(theta, 12).tolist()))

    res = TuneResult(names=["wc"], initial={"params": {"wc": 1.0}},
                     final={"params": {"wc": 2.0}}, baselines={"nelder_mead":
                                                               {"params": {"wc": 3.0}}},
                     history=[], simulations=0, wall_s=0.0,
                     references={"tuned_pid": {"params": {"ki": 0.5, "kp": 4.0}}},
                     reference_problem=problem("pid"), problem=problem("adrc"))
    assert res.controller() == ("adrc", [2.0])
    assert res.controller("nelder_mead") == ("adrc", [3.0])
    assert res.controller("tuned_pid") == ("pid", [0.5, 4.0])
    with pytest.raises(ValueError, match="'tuned_pid'"):
        res.controller("simc_pid")
    res.problem = None
    with pytest.raises(ValueError, match="load_controller"):
        res.controller()


def test_renamed_names_work_for_now_with_a_deprecation_warning():
    """RobustConfig / RobustnessConfig are the plant batch and the loop constraints;
    ROBUSTNESS_KEYS of the analysis meant units; Plant was AbstractPlant.  The old names give
    the new objects with a DeprecationWarning; the *_KEYS tables are not in __all__."""
    import warnings

    import pytest

    import jadrc.analysis.robustness as rob
    import jadrc.plants
    import jadrc.tune
    import jadrc.tune.config as cfg

    old_new = [(jadrc.tune, "RobustConfig", jadrc.tune.PlantBatchConfig),
               (jadrc.tune, "RobustnessConfig", jadrc.tune.LoopConstraintsConfig),
               (cfg, "RobustConfig", cfg.PlantBatchConfig),
               (cfg, "RobustnessConfig", cfg.LoopConstraintsConfig),
               (rob, "ROBUSTNESS_KEYS", rob.ROBUSTNESS_UNITS),
               (jadrc.plants, "Plant", jadrc.plants.AbstractPlant)]
    for mod, old, new in old_new:
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            assert getattr(mod, old) is new
        assert [x.category for x in w] == [DeprecationWarning], (mod.__name__, old)
        assert new.__name__ if isinstance(new, type) else True
        assert old not in mod.__all__
    with pytest.raises(AttributeError, match="has no attribute 'RobustnesConfig'"):
        jadrc.tune.RobustnesConfig  # noqa: B018
    assert not [n for n in jadrc.tune.__all__ if n.endswith("_KEYS")]
    assert jadrc.tune.TUNE_KEYS  # still importable (the command line's help reads it)

"""``[scenario]`` (or a weighted list ``[[scenario]]``): horizon, initial state, settling
band, window, and the reference, disturbance and noise signals."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .. import signals as _signals
from .._schema import (
    BOOL,
    INT1,
    NONNEG,
    NUM,
    NUMLIST,
    NUMS,
    POS,
    Choice,
    SpecError,
    check_table,
    construct,
)

__all__ = ["Scenario", "parse_signal", "scenario_items"]

SCENARIO_KEYS = {
    "t_final": (POS, 8.0, "horizon, s"),
    "dt": (POS, 0.001, "integration step for a continuous controller, s"),
    "substeps": (INT1, 1, "RK4 substeps of the plant per sample"),
    "seed": ("integer >= 0", 0, "PRNG seed of the measurement noise"),
    "x0": (NUMLIST, None, "initial plant state (default: at rest)"),
    "settle_band": (POS, 0.02, "settling band, fraction of the step"),
    "window": (NUMLIST, None, "[t_start, t_end] of the integral metrics"),
    "weight": (NONNEG, 1.0, "weight of this scenario in the tuning cost (a [[scenario]] list)"),
    "tracking": (Choice("ise", "iae", "itae"), None,
                 "tracking measure of this scenario (default: tune.cost.tracking)"),
}
#: ``name`` (a string) is checked apart: it names the scenario in reports and file names
NAME_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


@dataclass(frozen=True)
class Scenario:
    """One scenario of a spec: its name, its weight and tracking measure in the tuning cost
    (``tracking=None``: ``tune.cost.tracking``), and the keyword arguments of
    :func:`jadrc.simulate` that run it."""

    name: str
    weight: float
    tracking: str | None
    sim_kwargs: dict


def scenario_items(raw):
    """``[(path, table, default name)]`` of ``[scenario]`` (one table) or ``[[scenario]]``
    (a list of tables); names are checked (a string of letters, digits, ``_ . -``; unique)."""
    if isinstance(raw, list):
        if not raw:
            raise SpecError("scenario: an empty list; give at least one [[scenario]] table")
        items = [(f"scenario[{i}]", d, f"scenario{i + 1}") for i, d in enumerate(raw)]
    else:
        items = [("scenario", raw, "scenario")]
    seen = {}
    out = []
    for path, d, default in items:
        if not isinstance(d, dict):
            raise SpecError(f"{path}: must be a table, got {type(d).__name__}")
        name = d.get("name", default)
        if not isinstance(name, str) or not NAME_RE.fullmatch(name):
            raise SpecError(f"{path}.name: must be a string of letters, digits, '_', '.' and "
                            f"'-' (it names the scenario in reports and file names), got "
                            f"{name!r}")
        if name in seen:
            raise SpecError(f"{path}.name: {name!r} is already the name of {seen[name]}; "
                            f"scenario names must be unique")
        seen[name] = path
        out.append((path, d, name))
    return out

SIGNAL_KEYS = {
    "constant": {"value": (NUM, 0.0, "")},
    "step": {"t0": (NUM, 0.0, "step time"), "amplitude": (NUM, 1.0, ""),
             "initial": (NUM, 0.0, "")},
    "steps": {"times": (NUMLIST, None, "switch times"), "values": (NUMLIST, None, "levels"),
              "initial": (NUM, 0.0, "")},
    "ramp": {"t0": (NUM, 0.0, ""), "slope": (NUM, 1.0, ""), "initial": (NUM, 0.0, "")},
    "smooth_step": {"t0": (NUM, 0.0, ""), "duration": (POS, 1.0, ""),
                    "amplitude": (NUM, 1.0, ""), "initial": (NUM, 0.0, ""),
                    "smoothness": ("integer >= 0", 4, "continuous derivatives")},
    "pulse": {"amplitude": (NUM, 1.0, ""), "period": (POS, 1.0, "s"),
              "width": (POS, 0.5, "fraction of the period, (0, 1]"),
              "delay": (NUM, 0.0, "s"), "bipolar": (BOOL, False, "alternate signs")},
    "sine": {"amplitude": (NUM, 1.0, ""), "omega": (NUM, 1.0, "rad/s"), "phase": (NUM, 0.0, ""),
             "offset": (NUM, 0.0, ""), "t0": (NUM, -math.inf, "start time")},
}
_SIGNAL_CLASSES = {"constant": _signals.Constant, "step": _signals.Step,
                   "steps": _signals.Steps, "ramp": _signals.Ramp,
                   "smooth_step": _signals.SmoothStep, "pulse": _signals.PulseTrain,
                   "sine": _signals.Sine}
NOISE_KEYS = {"std": (NUMS, None, "per-sample standard deviation (>= 0; a list: per output)"),
              "psd": (NUMS, None, "two-sided PSD, units^2/Hz; variance psd/dt per sample")}


def parse_signal(path, data):
    if isinstance(data, list):  # one signal per output of a MIMO plant
        if not data:
            raise SpecError(f"{path}: an empty list; give one signal table per output")
        return _signals.Stack([parse_signal(f"{path}[{i}]", d) for i, d in enumerate(data)])
    if not isinstance(data, dict):
        raise SpecError(f"{path}: must be a table with a 'type' key")
    kind = data.get("type")
    if kind not in SIGNAL_KEYS:
        raise SpecError(f"{path}.type: must be one of {', '.join(map(repr, SIGNAL_KEYS))}, "
                        f"got {kind!r}")
    kw = check_table(path, data, SIGNAL_KEYS[kind], extra=("type",))
    if kind == "steps" and ("times" not in kw or "values" not in kw):
        raise SpecError(f"{path}: type 'steps' needs 'times' and 'values'")
    if kind == "pulse" and kw["width"] > 1:
        raise SpecError(f"{path}.width: must be a fraction of the period in (0, 1], "
                        f"got {kw['width']}")
    return construct(path, _SIGNAL_CLASSES[kind], **kw)

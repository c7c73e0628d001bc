"""``[scenario]``: horizon, initial state, settling band, window, and the reference,
disturbance and noise signals."""

from __future__ import annotations

import math

from .. import signals as _signals
from .._schema import BOOL, INT1, NUM, NUMLIST, NUMS, POS, SpecError, check_table
from ._build import construct

__all__ = ["SCENARIO_KEYS", "SIGNAL_KEYS", "NOISE_KEYS", "parse_signal"]

SCENARIO_KEYS = {
    "t_final": (POS, 8.0, "horizon, s"),
    "dt": (POS, 0.001, "integration step for a continuous controller, s"),
    "substeps": (INT1, 1, "RK4 substeps of the plant per sample"),
    "seed": ("integer >= 0", 0, "PRNG seed of the measurement noise"),
    "x0": (NUMLIST, None, "initial plant state (default: at rest)"),
    "settle_band": (POS, 0.02, "settling band, fraction of the step"),
    "window": (NUMLIST, None, "[t_start, t_end] of the integral metrics"),
}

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

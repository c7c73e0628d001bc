"""``[controller]``: an LADRC for a SISO plant, a DDC (one LADRC per loop) for a square MIMO
plant; ``settling_time`` / ``wo_ratio`` give the bandwidths from specifications."""

from __future__ import annotations

import math

from .._schema import (
    BOOL,
    BOOLPAIR,
    INT1,
    INTS,
    NONNEG,
    NUM,
    NUMLIST,
    NUMS,
    POS,
    Choice,
    SpecError,
    check_table,
)
from ..analysis.design import wc_from_settling_time
from ..control import DDC, FORMS, LADRC, PID
from ..control.pid import ANTI_WINDUP, PID_FORMS
from ._build import construct
from .scenario import SCENARIO_KEYS

__all__ = ["siso_controller", "ddc_controller"]

_TYPE = (Choice("ladrc", "pid"), "ladrc", "ladrc (default) or pid (the reference controller)")

CONTROLLER_KEYS = {
    "type": _TYPE,
    "order": (INT1, 2, "plant order n (the ESO has n + 1 states)"),
    "b0": (NUM, 1.0, "input gain estimate, nonzero"),
    "wc": (POS, None, "controller bandwidth, rad/s (this or settling_time required)"),
    "settling_time": (POS, None, "desired settling time, s: sets wc = tau_n(settle_band) / ts "
                                 "(jadrc.analysis.design.wc_from_settling_time; instead of wc)"),
    "wo": (POS, None, "observer bandwidth, rad/s (this or wo_ratio required)"),
    "wo_ratio": (POS, None, "wo = wo_ratio * wc (instead of wo; > 1, usually 3 to 10)"),
    "dt": (POS, 0.001, "sample time, s; set continuous = true for a continuous controller"),
    "continuous": (BOOL, False, "continuous-time controller, integrated with the plant"),
    "discretization": (Choice("zoh", "euler"), "zoh",
                       "discrete ESO: ZOH current observer or Euler"),
    "u_min": (NUM, -math.inf, "lower control limit (may be -inf)"),
    "u_max": (NUM, math.inf, "upper control limit (may be inf)"),
    "model_info": (Choice("none", "partial", "complete"), "none",
                   "known model information in the ESO (nonlinear37: ESO1/ESO2/ESO3)"),
    "rate_limit": (POS, None, "bound on |du/dt|, units of u per second (discrete)"),
    "half_gain": (BOOLPAIR, (False, False), "[halve controller gains, halve observer gains] "
                                            "(Herbst 2020)"),
    "form": (Choice(*FORMS), "positional",
             "positional, incremental (velocity), error-based or transfer-function form"),
    "td_speed": (POS, None, "Han tracking differentiator on r: acceleration bound (discrete)"),
    "td_h": (POS, None, "TD filter factor h0, s (default dt)"),
    "eso_fal_delta": (POS, None, "nonlinear (fal) ESO: linear-region half-width of y - yhat"),
    "eso_fal_alpha": (NUMLIST, None, "fal ESO exponents, n + 1 values (default 1, 1/2, ...)"),
    "sef_fal_delta": (POS, None, "nonlinear (fal) error feedback: linear-region half-width"),
    "sef_fal_alpha": (NUMLIST, None, "fal feedback exponents, n values (default 0.75 ... 1.5)"),
    "input_delay": (NONNEG, 0.0, "feed the ESO the control delayed by this many s (match the "
                                 "plant's input_delay)"),
    "r_tau": (POS, None, "2-DOF setpoint path: the reference through n first-order lags of "
                         "this time constant, s, their derivatives fed forward (the feedback "
                         "loop unchanged; tunable)"),
}

# [controller] with type = "pid": jadrc.control.PID (discrete)
PID_KEYS = {
    "type": _TYPE,
    "kp": (POS, None, "proportional gain (required; > 0; K of the series form)"),
    "ki": (NONNEG, 0.0, "integral gain, 1/s (parallel form)"),
    "kd": (NONNEG, 0.0, "derivative gain, s (parallel form)"),
    "form": (Choice(*PID_FORMS), "parallel", "parallel (kp, ki, kd) or series "
                                             "K (1 + 1/(ti s)) (1 + td s) (kp, ti, td)"),
    "ti": (POS, None, "integral time, s (series form)"),
    "td": (NONNEG, None, "derivative time, s (series form)"),
    "n_filter": (POS, 10.0, "derivative filter: T_f = kd / (kp n_filter)"),
    "b": (NONNEG, 1.0, "setpoint weight of the proportional part"),
    "c": (NONNEG, 0.0, "setpoint weight of the derivative part (0: derivative on y)"),
    "u_min": (NUM, -math.inf, "lower control limit"),
    "u_max": (NUM, math.inf, "upper control limit"),
    "anti_windup": (Choice(*ANTI_WINDUP), "back_calculation", "integrator anti-windup"),
    "tt": (POS, None, "back-calculation tracking time, s (default sqrt(ti td), ti for a PI)"),
    "sign": (NUM, 1.0, "sign of the process gain: 1 or -1"),
    "dt": (POS, 0.001, "sample time, s"),
}

# [controller] of a square MIMO plant: one LADRC loop per output (jadrc.DDC)
DDC_KEYS = {
    "order": (INTS, 1, "loop orders n_i (one per loop; a number applies to every loop)"),
    "b0": (NUMS, 1.0, "input gain estimates b0_ii, nonzero"),
    "wc": (NUMS, None, "controller bandwidths, rad per time unit (required)"),
    "wo": (NUMS, None, "observer bandwidths (required)"),
    "dt": (POS, 0.001, "sample time"),
    "continuous": (BOOL, False, "continuous-time loops"),
    "discretization": (Choice("zoh", "euler"), "zoh", "discrete ESOs"),
    "u_min": (NUMS, -math.inf, "lower limits per loop"),
    "u_max": (NUMS, math.inf, "upper limits per loop"),
    "pairing": (INTS, None, "input driven by each loop, 1-based (default 1, 2, ...)"),
    "input_delays": (NUMLIST, None, "per loop: feed its ESO the control delayed by this much "
                                    "(its channel's dead time; multiples of dt)"),
}


def siso_controller(data, plant):
    """``(LADRC or PID, dt)`` of the ``[controller]`` table of a SISO plant."""
    raw = data["controller"]
    if isinstance(raw, dict) and raw.get("type", "ladrc") not in ("ladrc", "pid"):
        raise SpecError(f"controller.type: must be one of 'ladrc', 'pid', got {raw['type']!r}")
    if isinstance(raw, dict) and raw.get("type") == "pid":
        c = check_table("controller", raw, PID_KEYS)
        c.pop("type")
        if "kp" not in c:
            raise SpecError(f"controller.kp: required ({PID_KEYS['kp'][2]})")
        return construct("controller", PID, **c), c["dt"]
    c = check_table("controller", raw, CONTROLLER_KEYS)
    c.pop("type")
    sc_raw = data.get("scenario", {})
    _bandwidths(c, sc_raw.get("settle_band", SCENARIO_KEYS["settle_band"][1])
                if isinstance(sc_raw, dict) else 0.02)
    model = None
    level = c.pop("model_info")
    if level != "none":
        try:
            model = plant.eso_model(level, b0=c["b0"])
        except ValueError:
            raise SpecError(f"controller.model_info: plant type {data['plant']['type']!r} "
                            f"provides no model information; use 'none'") from None
    dt = None if c.pop("continuous") else c["dt"]
    c.pop("dt")
    for k in ("eso_fal_alpha", "sef_fal_alpha"):
        if k in c:
            c[k] = tuple(c[k])
    return construct("controller", LADRC, dt=dt, model=model, **c), dt


def ddc_controller(raw, plant):
    """``[controller]`` of a square MIMO plant: a :class:`jadrc.DDC` (lists, one per loop)."""
    m = plant.n_outputs
    if plant.n_inputs != m:
        raise SpecError(f"controller: DDC needs a square plant, this one has {plant.n_inputs} "
                        f"inputs and {m} outputs")
    if isinstance(raw, dict):
        extra = sorted(set(raw) - set(DDC_KEYS))
        if extra:
            raise SpecError(f"controller.{extra[0]}: not available for a {m}-loop (DDC) "
                            f"controller; allowed: {', '.join(DDC_KEYS)}")
    c = check_table("controller", raw, DDC_KEYS)
    for req in ("wc", "wo"):
        if req not in c:
            raise SpecError(f"controller.{req}: required ({DDC_KEYS[req][2]})")
    for k in ("order", "b0", "wc", "wo", "u_min", "u_max", "pairing", "input_delays"):
        v = c.get(k)
        if isinstance(v, list) and len(v) != m:
            raise SpecError(f"controller.{k}: must have {m} values (one per loop), got {len(v)}")
    orders = c["order"] if isinstance(c["order"], list) else [c["order"]] * m
    pairing = None
    if "pairing" in c:
        p = c["pairing"] if isinstance(c["pairing"], list) else [c["pairing"]]
        pairing = [v - 1 for v in p]
    dt = None if c["continuous"] else c["dt"]
    ctrl = construct("controller", DDC, orders=orders, b0=c["b0"], wc=c["wc"], wo=c["wo"],
                      dt=dt, discretization=c["discretization"], u_min=c["u_min"],
                      u_max=c["u_max"], pairing=pairing, input_delays=c.get("input_delays"))
    return ctrl, dt


def _bandwidths(c, band):
    """``settling_time`` -> ``wc`` and ``wo_ratio`` -> ``wo`` (each instead of the other)."""
    for direct, derived in (("wc", "settling_time"), ("wo", "wo_ratio")):
        if direct in c and derived in c:
            raise SpecError(f"controller: give {direct} or {derived}, not both")
        if direct not in c and derived not in c:
            raise SpecError(f"controller.{direct}: required ({CONTROLLER_KEYS[direct][2]})")
    if "settling_time" in c:
        ts = c.pop("settling_time")
        try:
            c["wc"] = wc_from_settling_time(ts, c["order"], band=band,
                                            half_gain=c["half_gain"][0])
        except ValueError as e:
            raise SpecError(f"controller.settling_time: {e}") from None
    if "wo_ratio" in c:
        ratio = c.pop("wo_ratio")
        if ratio <= 1:
            raise SpecError(f"controller.wo_ratio: must be > 1 (the observer faster than the "
                            f"loop), got {ratio}")
        c["wo"] = ratio * c["wc"]

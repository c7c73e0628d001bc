"""``[plant]``: the plant types, their keys and the plant built from them."""

from __future__ import annotations

import numpy as np

from .._schema import BOOL, MATRIX, NONNEG, NUM, NUMLIST, POS, SpecError, check_table
from ..plants import (
    CSTR,
    LTIPlant,
    MotionStage,
    Nonlinear37,
    ProcessMatrix,
    ProcessPlant,
    WoodBerry,
)
from ._build import construct

__all__ = ["build_plant", "parse_plant"]

# type -> key -> (kind, default, help); default None means optional / not set
PLANT_KEYS = {
    "nonlinear37": {
        "a3": (NUM, 1.0, "coefficient of y'^3 in y'' = a3 y'^3 + a1 y + w + b u (eq. 3.7)"),
        "a1": (NUM, 1.0, "coefficient of y"),
        "b": (NUM, 1.0, "true input gain"),
    },
    "motion_stage": {
        "inertia_scale": (POS, 1.0, "inertia multiplier (Fig. 5 uses 2)"),
        "J0": (POS, 0.02, "nominal inertia, kg m^2"),
        "Ku": (NUM, 0.5, "torque constant, N m / V"),
        "viscous": (NUM, 0.01, "viscous friction, N m s / rad"),
        "coulomb": (NUM, 0.02, "Coulomb friction, N m"),
        "coulomb_velocity": (POS, 0.01, "tanh smoothing velocity of Coulomb friction, rad/s"),
        "dead_zone": (NUM, 0.5, "drive dead zone half-width, V"),
    },
    "wood_berry": {
        "gain_scale": (POS, 1.0, "multiplies every gain K_ij (robustness studies)"),
        "tau_scale": (POS, 1.0, "multiplies every time constant T_ij"),
        "k_scale": (NUMLIST, [1.0, 1.0, 1.0, 1.0], "per-element gain scales (11, 12, 21, 22)"),
        "t_scale": (NUMLIST, [1.0, 1.0, 1.0, 1.0], "per-element time-constant scales"),
        "delays": (BOOL, False, "the published dead times 1, 3, 7, 3 min (multiples of dt)"),
        "K": (MATRIX, None, "2 x 2 gains (default Wood-Berry: 12.8, -18.9; 6.6, -19.4)"),
        "T": (MATRIX, None, "2 x 2 time constants, min (default 16.7, 21; 10.9, 14.4)"),
        "Kd": (NUMLIST, None, "feed-disturbance gains (default 3.8, 4.9)"),
        "Td": (NUMLIST, None, "feed-disturbance time constants, min (default 14.9, 13.2)"),
    },
    "cstr": {k: (NUM, v, d) for k, v, d in (
        ("V", 1.0, "reactor volume, m^3"), ("CA_in", 866.0, "feed concentration, kg/m^3"),
        ("k0", 4.108e8, "rate constant, 1/s"), ("E", 6.14e4, "activation energy, J/mol"),
        ("R", 8.314, "gas constant"), ("rho", 866.0, "density"), ("Cp", 1.791, "heat capacity"),
        ("Tin", 293.0, "feed temperature, K"), ("U", 30.0, "heat transfer coefficient"),
        ("A", 50.0, "heat transfer area, m^2"), ("MH", -140.0, "reaction enthalpy"),
        ("Vj", 0.2, "jacket volume, m^3"), ("rho_w", 998.0, "coolant density"),
        ("Cp_w", 4.181, "coolant heat capacity"), ("Tw", 290.0, "coolant inlet temperature, K"))},
    "process": {
        "K": (NUM, 1.0, "static gain (nonzero; output units per input unit, or per second "
                        "for an integrating process)"),
        "tau": (NUMLIST, [1.0], "lag time constants, s (one or more, each > 0)"),
        "tz": (NUM, 0.0, "zero time constant, s: numerator (1 + tz s); tz < 0 is a "
                         "non-minimum-phase zero"),
        "dead_time": (NONNEG, 0.0, "dead time, s (any value: a fractional delay in the "
                                   "sampled loop)"),
        "max_dead_time": (NONNEG, None, "the delay line's length, s (default dead_time; "
                                        "set it to the largest dead_time a sweep or robust "
                                        "batch uses)"),
        "integrating": (BOOL, False, "an integrator in series (G(s) / s)"),
    },
    "process_matrix": {
        "K": (MATRIX, None, "n x m gains K_ij of y_i <- u_j (required, each nonzero)"),
        "tau1": (MATRIX, None, "n x m lag time constants (required, each > 0)"),
        "tau2": (MATRIX, None, "n x m second lags (0: a first-order element; default all 0)"),
        "tz": (MATRIX, None, "n x m zero time constants, numerator (1 + tz s) (second-order "
                             "elements only; default all 0)"),
        "dead_time": (MATRIX, None, "n x m dead times (multiples of the controller's dt; "
                                    "default all 0)"),
        "gain_scale": (POS, 1.0, "multiplies every gain (robustness studies)"),
        "tau_scale": (POS, 1.0, "multiplies every time constant"),
    },
    "ogunnaike_ray": {
        "gain_scale": (POS, 1.0, "multiplies every gain of the Ogunnaike-Ray column (time in "
                                 "minutes; dead times 1-9.4 min: dt a divisor of 0.1 min)"),
        "tau_scale": (POS, 1.0, "multiplies every time constant"),
    },
    "lti": {
        "num": (NUMLIST, None, "SISO transfer function numerator, highest power first"),
        "den": (NUMLIST, None, "SISO transfer function denominator, highest power first"),
        "A": (MATRIX, None, "state matrix (instead of num/den)"),
        "B": (MATRIX, None, "input matrix"),
        "C": (MATRIX, None, "output matrix"),
        "E": (MATRIX, None, "disturbance matrix (default B: input disturbance)"),
    },
}

INPUT_DELAY_KEY = {
    "input_delay": (NONNEG, 0.0, "input dead time, s (a multiple of the controller's dt; any "
                                 "plant type)"),
    # the operating point of a model in deviation variables (jadrc autotune --from-step)
    "u_op": (NUM, 0.0, "the actuator's absolute value where the model's input is 0 (a model in "
                       "deviation variables): jadrc export writes the limits as u_op + "
                       "[controller] u_min / u_max, in the actuator's units"),
    "y_op": (NUM, 0.0, "the measurement's absolute value where the model's output is 0 "
                       "(recorded in the export's header)"),
}


def build_plant(kind: str, params: dict, dt=None):
    """A plant of spec type ``kind`` from its parameters (values may be traced arrays)."""
    if kind == "nonlinear37":
        return Nonlinear37(**params)
    if kind == "motion_stage":
        return MotionStage(**params)
    if kind == "wood_berry":
        kw = {k: v for k, v in params.items() if k != "delays"}
        delays = bool(params.get("delays", False))
        return WoodBerry(**kw, delays=delays, dt=dt if delays else None)
    if kind == "cstr":
        return CSTR(**params)
    if kind == "ogunnaike_ray":
        return ProcessMatrix.ogunnaike_ray(dt=dt, **params)
    if kind == "process_matrix":
        return ProcessMatrix(**params, dt=dt)
    if kind == "process":
        return ProcessPlant(**params, dt=dt)
    if "num" in params:
        return LTIPlant.from_tf(num=params["num"], den=params["den"])
    return LTIPlant(A=params["A"], B=params["B"], C=params["C"], E=params.get("E"))


def parse_plant(data, dt=None):
    """``(plant, type, parameters)`` of the ``[plant]`` table (``input_delay`` is applied by
    :func:`jadrc.config.spec.parse_spec` once the controller's ``dt`` is known)."""
    if not isinstance(data, dict):
        raise SpecError("plant: must be a table with a 'type' key")
    kind = data.get("type")
    if kind not in PLANT_KEYS:
        raise SpecError(f"plant.type: must be one of {', '.join(map(repr, PLANT_KEYS))}, "
                        f"got {kind!r}")
    kw = check_table("plant", data, {**PLANT_KEYS[kind], **INPUT_DELAY_KEY}, extra=("type",))
    for k in INPUT_DELAY_KEY:  # applied by parse_spec / read by jadrc export
        kw.pop(k)
    if kind == "lti":
        if "num" in kw or "den" in kw:
            if "num" not in kw or "den" not in kw or any(k in kw for k in "ABCE"):
                raise SpecError("plant: an 'lti' plant takes either num and den, or A, B, C "
                                "(and E)")
        elif not all(k in kw for k in "ABC"):
            raise SpecError("plant: an 'lti' plant needs num and den, or A, B and C")
    if kind == "process" and dt is None and (kw.get("dead_time", 0.0) or
                                             kw.get("max_dead_time", 0.0)):
        raise SpecError("plant.dead_time: needs a discrete controller (continuous = false): the "
                        "delay line runs in the sampled loop")
    if kind == "process_matrix" and not all(k in kw for k in ("K", "tau1")):
        raise SpecError("plant: a 'process_matrix' plant needs K and tau1 (n x m matrices)")
    if kind in ("process_matrix", "ogunnaike_ray") and dt is None:
        raise SpecError(f"plant.type: a {kind!r} plant needs a discrete controller (continuous = "
                        "false): its dead times are delay lines of the sampled loop")
    if kind == "wood_berry":
        for k, shape in (("K", (2, 2)), ("T", (2, 2)), ("Kd", (2,)), ("Td", (2,))):
            if k in kw and np.shape(kw[k]) != shape:
                raise SpecError(f"plant.{k}: must have shape {list(shape)}, got "
                                f"{list(np.shape(kw[k]))}")
    return construct("plant", build_plant, kind=kind, params=kw, dt=dt), kind, kw

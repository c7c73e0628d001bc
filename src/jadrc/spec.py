"""TOML spec -> validated objects, with clear errors naming the key path.

A spec has three tables (see ``jadrc show-spec`` for the embedded default)::

    [plant]        type = "nonlinear37" | "motion_stage" | "lti", plus that type's parameters
    [controller]   order, b0, wc, wo, dt, discretization, u_min, u_max, model_info
    [scenario]     t_final, substeps, seed, x0, and sub-tables reference, disturbance, noise

Every key, its type, default and allowed range is in :data:`SCHEMA` (also printed by
``jadrc simulate --help``).  Unknown keys, wrong types and out-of-range values raise
:class:`SpecError` (a ``ValueError``) whose message starts with the key path.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import jax
import numpy as np

from . import signals as _signals
from ._schema import (
    BOOL,
    BOOLPAIR,
    INT1,
    INTS,
    MATRIX,
    NONNEG,
    NUM,
    NUMLIST,
    NUMS,
    POS,
    SpecError,
    check_table,
    format_keys,
)
from .controllers import FORMS, LADRC
from .ddc import DDC
from .plants import CSTR, InputDelay, LTIPlant, MotionStage, Nonlinear37, WoodBerry

__all__ = ["SpecError", "Spec", "load_spec", "parse_spec", "default_spec_text", "SCHEMA",
           "describe_schema"]


# key -> (kind, default, help); default None means optional / not set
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
    "lti": {
        "num": (NUMLIST, None, "SISO transfer function numerator, highest power first"),
        "den": (NUMLIST, None, "SISO transfer function denominator, highest power first"),
        "A": (MATRIX, None, "state matrix (instead of num/den)"),
        "B": (MATRIX, None, "input matrix"),
        "C": (MATRIX, None, "output matrix"),
        "E": (MATRIX, None, "disturbance matrix (default B: input disturbance)"),
    },
}

INPUT_DELAY_KEY = {"input_delay": (NONNEG, 0.0, "input dead time, s (a multiple of the "
                                                "controller's dt; any plant type)")}

CONTROLLER_KEYS = {
    "order": (INT1, 2, "plant order n (the ESO has n + 1 states)"),
    "b0": (NUM, 1.0, "input gain estimate, nonzero"),
    "wc": (POS, None, "controller bandwidth, rad/s (this or settling_time required)"),
    "settling_time": (POS, None, "desired settling time, s: sets wc = tau_n(settle_band) / ts "
                                 "(jadrc.design.wc_from_settling_time; instead of wc)"),
    "wo": (POS, None, "observer bandwidth, rad/s (this or wo_ratio required)"),
    "wo_ratio": (POS, None, "wo = wo_ratio * wc (instead of wo; > 1, usually 3 to 10)"),
    "dt": (POS, 0.001, "sample time, s; set continuous = true for a continuous controller"),
    "continuous": (BOOL, False, "continuous-time controller, integrated with the plant"),
    "discretization": ("'zoh' | 'euler'", "zoh", "discrete ESO: ZOH current observer or Euler"),
    "u_min": (NUM, -math.inf, "lower control limit (may be -inf)"),
    "u_max": (NUM, math.inf, "upper control limit (may be inf)"),
    "model_info": ("'none' | 'partial' | 'complete'", "none",
                   "known model information in the ESO (nonlinear37: ESO1/ESO2/ESO3)"),
    "rate_limit": (POS, None, "bound on |du/dt|, units of u per second (discrete)"),
    "half_gain": (BOOLPAIR, (False, False), "[halve controller gains, halve observer gains] "
                                            "(Herbst 2020)"),
    "form": ("'" + "' | '".join(FORMS) + "'", "positional",
             "positional, incremental (velocity), error-based or transfer-function form"),
    "td_speed": (POS, None, "Han tracking differentiator on r: acceleration bound (discrete)"),
    "td_h": (POS, None, "TD filter factor h0, s (default dt)"),
    "eso_fal_delta": (POS, None, "nonlinear (fal) ESO: linear-region half-width of y - yhat"),
    "eso_fal_alpha": (NUMLIST, None, "fal ESO exponents, n + 1 values (default 1, 1/2, ...)"),
    "sef_fal_delta": (POS, None, "nonlinear (fal) error feedback: linear-region half-width"),
    "sef_fal_alpha": (NUMLIST, None, "fal feedback exponents, n values (default 0.75 ... 1.5)"),
    "input_delay": (NONNEG, 0.0, "feed the ESO the control delayed by this many s (match the "
                                 "plant's input_delay)"),
}

# [controller] of a square MIMO plant: one LADRC loop per output (jadrc.DDC)
DDC_KEYS = {
    "order": (INTS, 1, "loop orders n_i (one per loop; a number applies to every loop)"),
    "b0": (NUMS, 1.0, "input gain estimates b0_ii, nonzero"),
    "wc": (NUMS, None, "controller bandwidths, rad per time unit (required)"),
    "wo": (NUMS, None, "observer bandwidths (required)"),
    "dt": (POS, 0.001, "sample time"),
    "continuous": (BOOL, False, "continuous-time loops"),
    "discretization": ("'zoh' | 'euler'", "zoh", "discrete ESOs"),
    "u_min": (NUMS, -math.inf, "lower limits per loop"),
    "u_max": (NUMS, math.inf, "upper limits per loop"),
    "pairing": (INTS, None, "input driven by each loop, 1-based (default 1, 2, ...)"),
    "input_delays": (NUMLIST, None, "per loop: feed its ESO the control delayed by this much "
                                    "(its channel's dead time; multiples of dt)"),
}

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

SCHEMA = {"plant": {**PLANT_KEYS, "(any type)": INPUT_DELAY_KEY}, "controller": CONTROLLER_KEYS,
          "controller (MIMO plants: DDC)": DDC_KEYS, "scenario": SCENARIO_KEYS,
          "scenario.reference / scenario.disturbance": SIGNAL_KEYS, "scenario.noise": NOISE_KEYS}


@dataclass
class Spec:
    """A validated spec: the objects and the keyword arguments of :func:`jadrc.simulate`."""

    plant: Any
    controller: Any
    sim_kwargs: dict
    raw: dict = field(repr=False)
    source: str = "<spec>"
    plant_kind: str = ""
    plant_params: dict = field(default_factory=dict)
    tune: Any = None
    sweep: Any = None


def _construct(path, fn, **kw):
    try:
        return fn(**kw)
    except SpecError:
        raise
    except (ValueError, TypeError) as e:
        raise SpecError(f"{path}: {e}") from None


def _signal(path, data):
    if isinstance(data, list):  # one signal per output of a MIMO plant
        if not data:
            raise SpecError(f"{path}: an empty list; give one signal table per output")
        return _signals.Stack([_signal(f"{path}[{i}]", d) for i, d in enumerate(data)])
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
    return _construct(path, _SIGNAL_CLASSES[kind], **kw)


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
    if "num" in params:
        return LTIPlant.from_tf(num=params["num"], den=params["den"])
    return LTIPlant(A=params["A"], B=params["B"], C=params["C"], E=params.get("E"))


def _plant(data, dt=None):
    if not isinstance(data, dict):
        raise SpecError("plant: must be a table with a 'type' key")
    kind = data.get("type")
    if kind not in PLANT_KEYS:
        raise SpecError(f"plant.type: must be one of {', '.join(map(repr, PLANT_KEYS))}, "
                        f"got {kind!r}")
    kw = check_table("plant", data, {**PLANT_KEYS[kind], **INPUT_DELAY_KEY}, extra=("type",))
    kw.pop("input_delay")
    if kind == "lti":
        if "num" in kw or "den" in kw:
            if "num" not in kw or "den" not in kw or any(k in kw for k in "ABCE"):
                raise SpecError("plant: an 'lti' plant takes either num and den, or A, B, C "
                                "(and E)")
        elif not all(k in kw for k in "ABC"):
            raise SpecError("plant: an 'lti' plant needs num and den, or A, B and C")
    if kind == "wood_berry":
        for k, shape in (("K", (2, 2)), ("T", (2, 2)), ("Kd", (2,)), ("Td", (2,))):
            if k in kw and np.shape(kw[k]) != shape:
                raise SpecError(f"plant.{k}: must have shape {list(shape)}, got "
                                f"{list(np.shape(kw[k]))}")
    return _construct("plant", build_plant, kind=kind, params=kw, dt=dt), kind, kw


def _siso_controller(data, plant):
    c = check_table("controller", data["controller"], CONTROLLER_KEYS)
    sc_raw = data.get("scenario", {})
    _bandwidths(c, sc_raw.get("settle_band", SCENARIO_KEYS["settle_band"][1])
                if isinstance(sc_raw, dict) else 0.02)
    model = None
    level = c.pop("model_info")
    if level != "none":
        if not hasattr(plant, "eso_model"):
            raise SpecError(f"controller.model_info: plant type {data['plant']['type']!r} "
                            f"provides no model information; use 'none'")
        model = plant.eso_model(level, b0=c["b0"])
    dt = None if c.pop("continuous") else c["dt"]
    c.pop("dt")
    for k in ("eso_fal_alpha", "sef_fal_alpha"):
        if k in c:
            c[k] = tuple(c[k])
    return _construct("controller", LADRC, dt=dt, model=model, **c), dt


def _ddc_controller(raw, plant):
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
    ctrl = _construct("controller", DDC, orders=orders, b0=c["b0"], wc=c["wc"], wo=c["wo"],
                      dt=dt, discretization=c["discretization"], u_min=c["u_min"],
                      u_max=c["u_max"], pairing=pairing, input_delays=c.get("input_delays"))
    return ctrl, dt


def parse_spec(data: dict, source: str = "<spec>") -> Spec:
    """Validate a parsed TOML document and build ``(plant, controller, simulate kwargs)``."""
    if not isinstance(data, dict):
        raise SpecError("spec: must be a TOML document with [plant], [controller], [scenario]")
    unknown = sorted(set(data) - {"plant", "controller", "scenario", "tune", "sweep",
                                 "description"})
    if unknown:
        raise SpecError(f"{unknown[0]}: unknown table; allowed: plant, controller, scenario, "
                        f"tune, sweep, description")
    if "plant" not in data:
        raise SpecError("plant: missing table [plant]")
    craw = data.get("controller")
    craw = craw if isinstance(craw, dict) else {}
    dt_hint = None if craw.get("continuous") else craw.get("dt", 0.001)
    dt_hint = dt_hint if isinstance(dt_hint, (int, float)) and dt_hint > 0 else None
    plant, plant_kind, plant_params = _plant(data["plant"], dt_hint)
    if "controller" not in data:
        raise SpecError("controller: missing table [controller]")
    if plant.n_outputs > 1:
        controller, dt = _ddc_controller(data["controller"], plant)
    else:
        controller, dt = _siso_controller(data, plant)
    delay = data["plant"].get("input_delay", 0.0)
    if delay:
        if dt is None:
            raise SpecError("plant.input_delay: needs a discrete controller (continuous = false)")
        plant = _construct("plant.input_delay", InputDelay, plant=plant, delay=delay, dt=dt)

    sc = data.get("scenario", {})
    s = check_table("scenario", sc, SCENARIO_KEYS, extra=("reference", "disturbance", "noise"))
    kw = dict(t_final=s["t_final"], substeps=s["substeps"], settle_band=s["settle_band"])
    if dt is None:
        kw["dt"] = s["dt"]
    if "x0" in s:
        inner = plant.plant if isinstance(plant, InputDelay) else plant
        if len(s["x0"]) != inner.n_states:
            raise SpecError(f"scenario.x0: must have {inner.n_states} values (the plant's "
                            f"states), got {len(s['x0'])}")
        kw["x0"] = plant.with_state(s["x0"]) if inner is not plant else s["x0"]
    if "window" in s:
        if len(s["window"]) != 2 or s["window"][0] >= s["window"][1]:
            raise SpecError(f"scenario.window: must be [t_start, t_end] with t_start < t_end, "
                            f"got {s['window']}")
        kw["window"] = tuple(s["window"])
    kw["reference"] = _signal("scenario.reference", sc["reference"]) if "reference" in sc \
        else _signals.Constant(0.0)
    if "disturbance" in sc:
        kw["disturbance"] = _signal("scenario.disturbance", sc["disturbance"])
    if "noise" in sc:
        n = check_table("scenario.noise", sc["noise"], NOISE_KEYS)
        if len(n) != 1:
            raise SpecError("scenario.noise: give exactly one of std or psd")
        (name, val), = n.items()
        if min(np.atleast_1d(val)) < 0:
            raise SpecError(f"scenario.noise.{name}: must be >= 0, got {val}")
        if isinstance(val, list) and len(val) != plant.n_outputs:
            raise SpecError(f"scenario.noise.{name}: must have {plant.n_outputs} values (one "
                            f"per output), got {len(val)}")
        kw["noise"] = _signals.WhiteNoise(**n)
    kw["key"] = jax.random.PRNGKey(s["seed"])
    if kw["t_final"] < (dt or kw.get("dt")):
        raise SpecError(f"scenario.t_final: must be at least one sample ({dt or kw.get('dt')} s)")
    tune = None
    if "tune" in data:
        from .tuning import parse_tune_table

        tune = parse_tune_table(data["tune"], plant_kind=plant_kind, plant_params=plant_params,
                                controller=controller, has_noise="noise" in kw)
    spec = Spec(plant=plant, controller=controller, sim_kwargs=kw, raw=data, source=source,
                plant_kind=plant_kind, plant_params=plant_params, tune=tune)
    if "sweep" in data:
        from .sweep import parse_sweep_table

        spec.sweep = parse_sweep_table(data["sweep"], spec)
    return spec


def _bandwidths(c, band):
    """``settling_time`` -> ``wc`` and ``wo_ratio`` -> ``wo`` (each instead of the other)."""
    from .design import wc_from_settling_time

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


def make_plant(spec, params):
    """The spec's plant rebuilt from (possibly traced) parameters, input delay included."""
    p = build_plant(spec.plant_kind, params, dt=getattr(spec.plant, "dt", None))
    if isinstance(spec.plant, InputDelay):
        p = InputDelay(p, spec.plant.delay, spec.plant.dt)
    return p


def default_spec_text() -> str:
    return resources.files("jadrc").joinpath("specs/default.toml").read_text()


def load_spec(path: str | Path | None = None) -> Spec:
    """Load and validate a TOML spec file (``None``: the embedded default)."""
    if path is None:
        text, source = default_spec_text(), "<embedded default>"
    else:
        p = Path(path)
        if not p.is_file():
            raise SpecError(f"spec: no such file: {p}")
        text, source = p.read_text(), str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"spec: {source} is not valid TOML: {e}") from None
    return parse_spec(data, source)


def describe_schema() -> str:
    """Every spec key with its type, default and meaning (for ``--help``)."""
    lines = []

    def dump(header, keys):
        lines.append(format_keys(header, keys))

    for kind, keys in PLANT_KEYS.items():
        dump(f'[plant] type = "{kind}"', keys)
    dump("[plant] (any type)", INPUT_DELAY_KEY)
    dump("[controller]", CONTROLLER_KEYS)
    dump("[controller] of a MIMO plant (wood_berry, cstr, lti with several outputs): DDC",
         DDC_KEYS)
    dump("[scenario]", SCENARIO_KEYS)
    for kind, keys in SIGNAL_KEYS.items():
        dump(f'[scenario.reference] or [scenario.disturbance] type = "{kind}"', keys)
    dump("[scenario.noise] (exactly one key)", NOISE_KEYS)
    return "\n".join(lines)

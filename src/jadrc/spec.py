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

from . import signals as _signals
from ._schema import (
    BOOL,
    BOOLPAIR,
    INT1,
    MATRIX,
    NONNEG,
    NUM,
    NUMLIST,
    POS,
    SpecError,
    check_table,
    format_keys,
)
from .controllers import FORMS, LADRC
from .plants import InputDelay, LTIPlant, MotionStage, Nonlinear37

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
NOISE_KEYS = {"std": (NUM, None, "per-sample standard deviation (>= 0)"),
              "psd": (NUM, None, "two-sided PSD, units^2/Hz; variance psd/dt per sample")}

SCHEMA = {"plant": {**PLANT_KEYS, "(any type)": INPUT_DELAY_KEY}, "controller": CONTROLLER_KEYS,
          "scenario": SCENARIO_KEYS,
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


def build_plant(kind: str, params: dict):
    """A plant of spec type ``kind`` from its parameters (values may be traced arrays)."""
    if kind == "nonlinear37":
        return Nonlinear37(**params)
    if kind == "motion_stage":
        return MotionStage(**params)
    if "num" in params:
        return LTIPlant.from_tf(num=params["num"], den=params["den"])
    return LTIPlant(A=params["A"], B=params["B"], C=params["C"], E=params.get("E"))


def _plant(data):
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
    return _construct("plant", build_plant, kind=kind, params=kw), kind, kw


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
    plant, plant_kind, plant_params = _plant(data["plant"])
    if "controller" not in data:
        raise SpecError("controller: missing table [controller]")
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
    controller = _construct("controller", LADRC, dt=dt, model=model, **c)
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
        if val < 0:
            raise SpecError(f"scenario.noise.{name}: must be >= 0, got {val}")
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
    p = build_plant(spec.plant_kind, params)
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
    dump("[scenario]", SCENARIO_KEYS)
    for kind, keys in SIGNAL_KEYS.items():
        dump(f'[scenario.reference] or [scenario.disturbance] type = "{kind}"', keys)
    dump("[scenario.noise] (exactly one key)", NOISE_KEYS)
    return "\n".join(lines)

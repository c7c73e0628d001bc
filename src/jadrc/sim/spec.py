"""The problem a spec describes (:class:`Spec`: plant, controller, scenarios, the parsed
``[tune]`` / ``[sweep]`` tables) and how it is built from Python objects (:func:`spec_of`: a
plant, a controller, scenarios as keyword dicts), checked with the spec parser's messages:
what :func:`jadrc.tune.autotune` and :func:`jadrc.sweep.run` build when they are given objects
instead of a TOML spec (:mod:`jadrc.config` parses the TOML)."""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field
from typing import Any

import jax

from .. import signals as _signals
from .._schema import SpecError, _plain, check_table
from ..plants import AbstractPlant, InputDelay
from .closed_loop import check_steps
from .scenario import NOISE_KEYS, SCENARIO_KEYS, Scenario, parse_signal, scenario_items

__all__ = ["Spec", "spec_of", "scenario_of", "build_scenario", "noise_table"]


@dataclass(frozen=True)
class Spec:
    """A validated spec: the objects and the keyword arguments of :func:`jadrc.simulate`, and
    the parsed ``[tune]`` / ``[sweep]`` tables (frozen; change with ``dataclasses.replace``)."""

    plant: Any
    controller: Any
    sim_kwargs: dict
    raw: dict = field(repr=False)
    source: str = "<spec>"
    plant_kind: str = ""
    plant_params: dict = field(default_factory=dict)
    tune: Any = None
    sweep: Any = None
    #: the TOML text the spec was read from ("" when built from a dict)
    text: str = field(default="", repr=False)
    #: every scenario (``[scenario]``: one; ``[[scenario]]``: the list); ``sim_kwargs`` is the
    #: first one's
    scenarios: tuple = ()


def build_scenario(path, s, plant, dt, name, reference, disturbance=None,
                   noise=None) -> Scenario:
    """:class:`Scenario` from the checked keys ``s`` of a scenario table (:data:`SCENARIO_KEYS`
    with defaults) and its signals (objects of :mod:`jadrc.signals`); ``dt`` the controller's
    sample time (None: continuous, ``s["dt"]`` integrates)."""
    kw = dict(t_final=s["t_final"], substeps=s["substeps"], settle_band=s["settle_band"])
    if dt is None:
        kw["dt"] = s["dt"]
    if "x0" in s:
        inner = plant.plant if isinstance(plant, InputDelay) else plant
        if len(s["x0"]) != inner.n_states:
            raise SpecError(f"{path}.x0: must have {inner.n_states} values (the plant's "
                            f"states), got {len(s['x0'])}")
        kw["x0"] = plant.with_state(s["x0"]) if inner is not plant else s["x0"]
    if "window" in s:
        if len(s["window"]) != 2 or s["window"][0] >= s["window"][1]:
            raise SpecError(f"{path}.window: must be [t_start, t_end] with t_start < t_end, "
                            f"got {s['window']}")
        if s["window"][0] >= s["t_final"] or s["window"][1] <= 0:
            raise SpecError(f"{path}.window: {s['window']} does not overlap the run "
                            f"[0, {s['t_final']:g}) s: every measure would be 0")
        kw["window"] = tuple(s["window"])
    kw["reference"] = reference
    if disturbance is not None:
        kw["disturbance"] = disturbance
    if noise is not None:
        kw["noise"] = noise
    kw["key"] = jax.random.PRNGKey(s["seed"])
    if kw["t_final"] < (dt or kw.get("dt")):
        raise SpecError(f"{path}.t_final: must be at least one sample ({dt or kw.get('dt')} s)")
    try:
        check_steps(kw["t_final"], dt or kw.get("dt"))
    except ValueError as e:
        raise SpecError(f"{path}.t_final: {e}") from None
    return Scenario(name=name, weight=s["weight"], tracking=s.get("tracking"), sim_kwargs=kw)

#: the keys of a scenario given as a dict: the spec's ``[scenario]`` keys, its signals and name
SCENARIO_ARGS = (*SCENARIO_KEYS, "reference", "disturbance", "noise", "name")


def _signal(path, v, plant):
    """A reference or disturbance: a :mod:`jadrc.signals` object, a number (a constant), a
    spec-style table (``{"type": "step", ...}``) or, for a MIMO plant, a list of those."""
    if isinstance(v, _signals.Signal):
        return v
    if isinstance(v, numbers.Real) and not isinstance(v, bool):
        return _signals.Constant(float(v))
    if isinstance(v, dict):
        return parse_signal(path, v)
    if isinstance(v, (list, tuple)) and v:
        return _signals.Stack([_signal(f"{path}[{i}]", x, plant) for i, x in enumerate(v)])
    raise SpecError(f"{path}: must be a jadrc.signals object (e.g. jadrc.signals.Step(t0=1.0, "
                    f"amplitude=1.0)), a number, a table with a 'type' key or a list of those "
                    f"(one per output), got {type(v).__name__}")


def noise_table(path, table, plant):
    """A measurement-noise table (``{std = ...}`` or ``{psd = ...}``, one value or one per
    output) -> :class:`jadrc.signals.WhiteNoise`, checked (the spec's ``[scenario.noise]`` and a
    Python scenario's ``noise`` dict)."""
    if isinstance(table, dict):
        table = {k: _plain(x) for k, x in table.items()}
    n = check_table(path, table, NOISE_KEYS)
    if len(n) != 1:
        raise SpecError(f"{path}: give exactly one of std or psd")
    (nk, val), = n.items()
    if min(val if isinstance(val, list) else [val]) < 0:
        raise SpecError(f"{path}.{nk}: must be >= 0, got {val}")
    if isinstance(val, list) and len(val) != plant.n_outputs:
        raise SpecError(f"{path}.{nk}: must have {plant.n_outputs} values (one per "
                        f"output), got {len(val)}")
    return _signals.WhiteNoise(**n)


def _noise(path, v, plant):
    """Measurement noise: a :class:`jadrc.signals.WhiteNoise`, or ``{"std": ...}`` /
    ``{"psd": ...}`` as in a spec (:func:`noise_table`)."""
    if v is None or isinstance(v, _signals.WhiteNoise):
        return v
    if isinstance(v, dict):
        return noise_table(path, v, plant)
    raise SpecError(f"{path}: must be a jadrc.signals.WhiteNoise or a dict {{std = ...}} / "
                    f"{{psd = ...}}, got {type(v).__name__}")


def scenario_of(path, d, plant, dt, name) -> Scenario:
    """One scenario given as a dict of keywords (the spec's ``[scenario]`` keys with signals as
    objects) -> :class:`Scenario`."""
    if not isinstance(d, dict):
        raise SpecError(f"{path}: must be a dict of scenario keys ({', '.join(SCENARIO_ARGS)}) "
                        f"or a jadrc.sim.scenario.Scenario, got {type(d).__name__}")
    s = check_table(path, {k: _plain(v) for k, v in d.items()
                           if k not in ("reference", "disturbance", "noise")},
                    SCENARIO_KEYS, extra=("name",))
    reference = _signal(f"{path}.reference", d["reference"], plant) if "reference" in d \
        else _signals.Constant(0.0)
    disturbance = _signal(f"{path}.disturbance", d["disturbance"], plant) \
        if d.get("disturbance") is not None else None
    return build_scenario(path, s, plant, dt, name, reference, disturbance,
                          _noise(f"{path}.noise", d.get("noise"), plant))


def spec_of(plant, controller, scenarios, *, source: str = "<python>", tune=None):
    """A :class:`~jadrc.config.spec.Spec` of ``plant`` (an :class:`~jadrc.plants.AbstractPlant`),
    ``controller`` (an LADRC, DDC or PID) and ``scenarios`` (a dict of scenario keywords, a
    :class:`Scenario`, or a list of those; names and weights as in ``[[scenario]]``), with the
    parsed ``[tune]`` config ``tune`` (or None)."""
    if not isinstance(plant, (AbstractPlant, InputDelay)):
        raise SpecError(f"plant: must be a jadrc.plants.AbstractPlant (e.g. jadrc.plants.LTI "
                        f"or a subclass of your own), got {type(plant).__name__}")
    n_out = getattr(controller, "n_outputs", None)
    if n_out is None or not hasattr(controller, "dt"):
        raise SpecError(f"controller: must be a jadrc controller (jadrc.LADRC, jadrc.DDC or "
                        f"jadrc.PID), got {type(controller).__name__}")
    if n_out != plant.n_outputs:
        raise SpecError(f"controller: it has {n_out} loop(s), the plant {plant.n_outputs} "
                        f"output(s)")
    if scenarios is None:
        raise SpecError("scenarios: required: a dict of scenario keys (e.g. "
                        "dict(t_final=8.0, reference=jadrc.signals.Step(t0=1.0))) or a list "
                        "of them")
    items = [scenarios] if isinstance(scenarios, (dict, Scenario)) else list(scenarios)
    if not items:
        raise SpecError("scenarios: an empty list; give at least one scenario")
    dt = controller.dt
    built = []
    # names checked as in a [[scenario]] list (scenario_items): the Scenario objects by theirs
    tables = [d if isinstance(d, dict) else {"name": d.name} for d in items]
    raw = tables if len(items) > 1 else tables[0]
    try:
        checked = scenario_items(raw)
    except SpecError as e:  # the argument's name in the message
        raise SpecError(str(e).replace("scenario", "scenarios")) from None
    for (path, _, name), d in zip(checked, items):
        path = path.replace("scenario", "scenarios", 1)
        built.append(d if isinstance(d, Scenario) else scenario_of(path, d, plant, dt, name))
    if len(built) > 1 and not sum(sc.weight for sc in built):
        raise SpecError("scenarios: every scenario has weight 0; give at least one a "
                        "weight > 0")
    return Spec(plant=plant, controller=controller, sim_kwargs=built[0].sim_kwargs, raw={},
                source=source, plant_kind=type(plant).__name__, tune=tune,
                scenarios=tuple(built))

"""TOML spec -> validated objects, with clear errors naming the key path.

A spec has three tables (see ``jadrc show-spec`` for the embedded default)::

    [plant]        type = "nonlinear37" | "motion_stage" | "lti", plus that type's parameters
    [controller]   order, b0, wc, wo, dt, discretization, u_min, u_max, model_info
    [scenario]     t_final, substeps, seed, x0, and sub-tables reference, disturbance, noise
                   (or a list [[scenario]] of such tables, each with a name and a weight in
                   the tuning cost: e.g. a setpoint step and a load step measured apart)

Every key, its type, default and allowed range is in :data:`SCHEMA` (also printed by
``jadrc simulate --help``).  Unknown keys, wrong types and out-of-range values raise
:class:`SpecError` (a ``ValueError``) whose message starts with the key path.
"""

from __future__ import annotations

import dataclasses
import tomllib
from importlib import resources
from pathlib import Path

from .. import signals as _signals
from .._schema import SpecError, check_table, format_keys
from ..plants import InputDelay
from ..sim.scenario import (
    NOISE_KEYS,
    SCENARIO_KEYS,
    SIGNAL_KEYS,
    Scenario,
    parse_signal,
    scenario_items,
)
from ..sim.spec import Spec, build_scenario, noise_table
from ..sweep.config import parse_sweep_table
from ..tune.parse import parse_tune_table
from ._build import construct
from .controller import CONTROLLER_KEYS, DDC_KEYS, ddc_controller, siso_controller
from .plant import INPUT_DELAY_KEY, PLANT_KEYS, parse_plant
from .schedule import SCHEDULE_KEYS, parse_schedule

__all__ = ["SpecError", "Spec", "load_spec", "parse_spec", "default_spec_text", "SCHEMA",
           "describe_schema"]


SCHEMA = {"plant": {**PLANT_KEYS, "(any type)": INPUT_DELAY_KEY}, "controller": CONTROLLER_KEYS,
          "controller (MIMO plants: DDC)": DDC_KEYS, "scenario": SCENARIO_KEYS,
          "scenario.reference / scenario.disturbance": SIGNAL_KEYS, "scenario.noise": NOISE_KEYS}



def parse_spec(data: dict, source: str = "<spec>", *, tables=("tune", "sweep")) -> Spec:
    """Validate a parsed TOML document and build ``(plant, controller, simulate kwargs)``.

    ``tables``: which of the optional ``[tune]`` / ``[sweep]`` tables to validate and parse
    (``jadrc simulate`` parses neither: it ignores them, so a mistake in ``[tune]`` does not
    stop a simulation; the others are then ``None`` in the :class:`Spec`)."""
    bad = sorted(set(tables) - {"tune", "sweep"})
    if bad:
        raise ValueError(f"tables: unknown {bad}; allowed: 'tune', 'sweep'")
    if not isinstance(data, dict):
        raise SpecError("spec: must be a TOML document with [plant], [controller], [scenario]")
    unknown = sorted(set(data) - {"plant", "controller", "scenario", "tune", "sweep",
                                 "description"})
    if unknown:
        raise SpecError(f"{unknown[0]}: unknown table; allowed: plant, controller, scenario, "
                        f"tune, sweep, description")
    if "description" in data and not isinstance(data["description"], str):
        raise SpecError(f"description: must be a string, got {data['description']!r}")
    if "plant" not in data:
        raise SpecError("plant: missing table [plant]")
    craw = data.get("controller")
    craw = craw if isinstance(craw, dict) else {}
    dt_hint = None if craw.get("continuous") else craw.get("dt", 0.001)
    dt_hint = dt_hint if isinstance(dt_hint, (int, float)) and dt_hint > 0 else None
    plant, plant_kind, plant_params = parse_plant(data["plant"], dt_hint)
    if "controller" not in data:
        raise SpecError("controller: missing table [controller]")
    schedule = None
    if isinstance(data["controller"], dict) and "schedule" in data["controller"]:
        data = {**data, "controller": dict(data["controller"])}
        schedule = data["controller"].pop("schedule")
    if plant.n_outputs > 1:
        controller, dt = ddc_controller(data["controller"], plant)
    else:
        controller, dt = siso_controller(data, plant)
    if schedule is not None:
        controller = parse_schedule(schedule, controller)
    delay = data["plant"].get("input_delay", 0.0)
    if delay:
        if dt is None:
            raise SpecError("plant.input_delay: needs a discrete controller (continuous = false)")
        plant = construct("plant.input_delay", InputDelay, plant=plant, delay=delay, dt=dt)

    scenarios = tuple(_scenario(path, sc, plant, dt, name)
                      for path, sc, name in scenario_items(data.get("scenario", {})))
    if len(scenarios) > 1 and not sum(sc.weight for sc in scenarios):
        raise SpecError("scenario: every [[scenario]] has weight 0; give at least one a "
                        "weight > 0")
    kw = scenarios[0].sim_kwargs
    tune = None
    if "tune" in data and "tune" in tables:
        tune = parse_tune_table(data["tune"], plant=plant, controller=controller,
                                has_noise=any("noise" in sc.sim_kwargs for sc in scenarios))
    spec = Spec(plant=plant, controller=controller, sim_kwargs=kw, raw=data, source=source,
                plant_kind=plant_kind, plant_params=plant_params, tune=tune,
                scenarios=scenarios)
    if "sweep" in data and "sweep" in tables:
        if len(scenarios) > 1:
            raise SpecError(f"sweep: a sweep runs one scenario; this spec has {len(scenarios)} "
                            f"[[scenario]] tables ({', '.join(sc.name for sc in scenarios)}); "
                            f"keep one (a [scenario] table) for the sweep")
        spec = dataclasses.replace(spec, sweep=parse_sweep_table(
            data["sweep"], spec, rebuild=lambda raw: parse_spec(raw, source, tables=())))
    return spec


def _scenario(path, sc, plant, dt, name) -> Scenario:
    """One scenario table -> :class:`Scenario` (its :func:`jadrc.simulate` keywords)."""
    s = check_table(path, sc, SCENARIO_KEYS, extra=("reference", "disturbance", "noise",
                                                    "name"))
    reference = parse_signal(f"{path}.reference", sc["reference"]) if "reference" in sc \
        else _signals.Constant(0.0)
    disturbance = parse_signal(f"{path}.disturbance", sc["disturbance"]) \
        if "disturbance" in sc else None
    noise = noise_table(f"{path}.noise", sc["noise"], plant) if "noise" in sc else None
    return build_scenario(path, s, plant, dt, name, reference, disturbance, noise)


def default_spec_text() -> str:
    return resources.files("jadrc").joinpath("specs/default.toml").read_text()


def load_spec(path: str | Path | None = None, *, tables=("tune", "sweep")) -> Spec:
    """Load and validate a TOML spec file (``None``: the embedded default); ``tables`` as in
    :func:`parse_spec`."""
    if path is None:
        text, source = default_spec_text(), "<embedded default>"
    else:
        p = Path(path)
        if p.is_dir():
            raise SpecError(f"spec: {p} is a directory; name a TOML spec file")
        if not p.is_file():
            raise SpecError(f"spec: no such file: {p}")
        text, source = p.read_text(), str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"spec: {source} is not valid TOML: {e}") from None
    return dataclasses.replace(parse_spec(data, source, tables=tables), text=text)


def schema_tables() -> list[tuple[str, dict]]:
    """The spec's key tables as ``(header, {key: (kind, default, meaning)})``, in the order
    ``--help`` and the documentation's key reference list them."""
    tables = [(f'[plant] type = "{kind}"', keys) for kind, keys in PLANT_KEYS.items()]
    tables += [
        ("[plant] (any type)", INPUT_DELAY_KEY),
        ("[controller]", CONTROLLER_KEYS),
        ("[controller] of a MIMO plant (wood_berry, cstr, process_matrix, ogunnaike_ray, lti "
         "with several outputs): DDC",
         DDC_KEYS),
        ("[controller.schedule] (gain scheduling of the LADRC or DDC)", SCHEDULE_KEYS),
        ("[scenario], or each [[scenario]] of a weighted list (name = \"...\" names it)",
         SCENARIO_KEYS)]
    tables += [(f'[scenario.reference] or [scenario.disturbance] type = "{kind}"', keys)
               for kind, keys in SIGNAL_KEYS.items()]
    tables.append(("[scenario.noise] (exactly one key)", NOISE_KEYS))
    return tables


def describe_schema() -> str:
    """Every spec key with its type, default and meaning (for ``--help``)."""
    return "\n".join(format_keys(header, keys) for header, keys in schema_tables())

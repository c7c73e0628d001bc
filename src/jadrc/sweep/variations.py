"""What a sweep varies: the sweepable names of a spec, the variation table, and one
variation applied to the scenario (every part through ``set_params`` by leaf path; plants
through :meth:`AbstractPlant.with_params`)."""

from __future__ import annotations

import equinox as eqx
import numpy as np

from .._params import param_names, set_params
from .._sampling import transform
from .._schema import SpecError

__all__ = ["targets", "check_names", "variation_table", "variation_rows", "random_draws",
           "check_values", "apply_variation", "DERIVED"]

DERIVED = {"wo_ratio": "wo = wo_ratio * wc", "b0_scale": "b0 = b0_scale * (the spec's b0)"}


def targets(spec) -> dict:
    """The sweepable names of a spec: ``{"plant.a3": ..., "controller.wo": ...}`` -> meaning."""
    kw = spec.sim_kwargs
    out = {}
    for n in spec.plant.parameter_names():
        if n.split(".")[0] in spec.plant_params or not spec.plant_params:
            out[f"plant.{n}"] = "plant parameter"
    for n in param_names(spec.controller):
        out[f"controller.{n}"] = "controller parameter"
    for n, meaning in DERIVED.items():
        out[f"controller.{n}"] = meaning
    for part in ("reference", "disturbance", "noise"):
        for n in param_names(kw.get(part)):
            out[f"{part}.{n}"] = f"{part} parameter"
    return out


def check_names(spec, names, path):
    allowed = targets(spec)
    for n in names:
        if n not in allowed:
            raise SpecError(f"{path}.{n}: not a sweepable scalar of this spec; allowed: "
                            f"{', '.join(allowed)}")
    s = set(names)
    for a, b in (("controller.wo", "controller.wo_ratio"),
                 ("controller.b0", "controller.b0_scale")):
        if a in s and b in s:
            raise SpecError(f"{path}: give {a} or {b}, not both")


def variation_table(cfg) -> dict:
    """Every variation's parameter values of the :class:`SweepConfig` ``cfg``:
    ``{name: (N,) array}``, grid-major order (the Monte Carlo sample index varies fastest)."""
    rows = variation_rows(cfg, np.arange(cfg.size))
    return {n: rows[:, i] for i, n in enumerate(cfg.names)}


def variation_rows(cfg, idx, draws=None) -> np.ndarray:
    """The values of the variations ``idx`` (an index array into the table of
    :func:`variation_table`) as a ``(len(idx), len(cfg.names))`` array, computed for those
    indices only (a chunk of a huge sweep needs O(chunk) memory).  ``draws``: the result of
    :func:`random_draws` (computed if None)."""
    idx = np.asarray(idx, dtype=np.int64)
    S = cfg.samples
    axes = list(cfg.grid.values())
    g, k = idx // S, idx % S
    cols = {}
    if axes:
        sub = np.unravel_index(g, tuple(len(a) for a in axes))
        for n, a, i in zip(cfg.grid, axes, sub):
            cols[n] = np.asarray(a, dtype=float)[i]
    draws = random_draws(cfg) if draws is None and cfg.random else (draws or {})
    for n, v in draws.items():
        cols[n] = v[k]  # the same draws at every grid point (common random numbers)
    out = np.empty((idx.size, len(cfg.names)))
    for j, n in enumerate(cfg.names):
        out[:, j] = cols[n]
    return out


def random_draws(cfg) -> dict:
    """The ``samples`` draws of every random axis: ``{name: (S,) array}`` (one independent
    stream per axis, in spec order)."""
    S = cfg.samples
    rng = np.random.default_rng(cfg.seed)
    out = {}
    for n, d in cfg.random.items():
        r = np.random.default_rng(rng.integers(2**63))
        if d["dist"] == "normal":
            out[n] = transform(d, None, r.standard_normal(S))
        else:
            out[n] = transform(d, r.random(S), None)
    return out


def _with_value(raw, spec, name, value):
    """A copy of the spec's TOML document with the swept ``name`` set to ``value``."""
    import copy

    from .._params import get_param

    raw = copy.deepcopy(raw)
    part, leaf = name.split(".", 1)
    if part == "controller" and leaf in DERIVED:
        base = "wo" if leaf == "wo_ratio" else "b0"
        ref = (float(np.ravel(np.asarray(get_param(spec.controller, "wc")))[0])
               if leaf == "wo_ratio" else
               float(np.ravel(np.asarray(get_param(spec.controller, "b0")))[0]))
        part, leaf, value = "controller", base, value * ref
    table = raw.get(part) if part in ("plant", "controller") else \
        raw.get("scenario", {}).get(part)
    if not isinstance(table, dict):
        return None
    field, _, idx = leaf.partition(".")
    if idx:
        if not isinstance(table.get(field), list):
            return None
        table[field][int(idx) - 1] = float(value)
    else:
        table[field] = float(value)
    return raw


def _current(spec, name) -> float:
    from .._params import get_param

    part, leaf = name.split(".", 1)
    if part == "controller" and leaf == "wo_ratio":
        c = spec.controller
        return float(np.ravel(np.asarray(c.wo))[0] / np.ravel(np.asarray(c.wc))[0])
    if part == "controller" and leaf == "b0_scale":
        return 1.0
    obj = {"plant": spec.plant, "controller": spec.controller}.get(part)
    if obj is None:
        obj = spec.sim_kwargs.get(part)
    return float(np.ravel(np.asarray(get_param(obj, leaf)))[0])


def check_values(spec, names_values: dict, path: str, rebuild):
    """Every swept value obeys the rules of the constructor it reaches (``b0`` nonzero,
    bandwidths and inertias positive, ...): the spec is rebuilt with each axis's smallest, largest
    and closest-to-zero value (the rules are signs and ranges: those are the values that can
    break one).  ``rebuild(raw)`` parses a TOML document (the config layer's ``parse_spec``).  An
    axis that does not map onto a spec key is not checked here."""
    raw = spec.raw
    for n, vals in names_values.items():
        v = np.asarray(vals, dtype=float)
        if v.size == 0:
            continue
        try:  # the spec's own value must rebuild, else the name is not checkable here
            probe = _with_value(raw, spec, n, _current(spec, n))
            if probe is None:
                continue
            rebuild(probe)
        except (ValueError, AttributeError, TypeError, IndexError, KeyError):
            continue
        part, leaf = n.split(".", 1)
        if part == "plant":
            try:
                spec.plant.check_range(leaf, float(v.min()), float(v.max()))
            except ValueError as e:
                raise SpecError(f"{path}.{n}: {e}") from None
        for x in sorted({float(v.min()), float(v.max()), float(v[np.argmin(np.abs(v))])}):
            try:
                rebuild(_with_value(raw, spec, n, x))
            except ValueError as e:
                raise SpecError(f"{path}.{n}: the value {x:g} is not allowed ({e}); every "
                                "swept value must satisfy the rules of the spec key") from None


def apply_variation(spec, names, row):
    """The scenario with the variation ``row`` (one value per name) set."""
    kw = spec.sim_kwargs
    parts = {"plant": spec.plant, "controller": spec.controller,
             "reference": kw.get("reference"), "disturbance": kw.get("disturbance"),
             "noise": kw.get("noise")}
    derived = {}
    for i, n in enumerate(names):
        part, leaf = n.split(".", 1)
        if part == "controller" and leaf in DERIVED:
            derived[leaf] = row[i]
            continue
        obj = parts[part]
        if part == "plant":
            parts[part] = obj.with_params([leaf], [row[i]])
        else:
            parts[part] = set_params(obj, [leaf], [row[i]])
    c = parts["controller"]
    if "b0_scale" in derived:
        c = eqx.tree_at(lambda o: o.b0, c, (derived["b0_scale"] * spec.controller.b0)
                        .astype(c.b0.dtype))
    if "wo_ratio" in derived:
        c = eqx.tree_at(lambda o: o.wo, c, (derived["wo_ratio"] * c.wc).astype(c.wo.dtype))
    parts["controller"] = c
    return parts

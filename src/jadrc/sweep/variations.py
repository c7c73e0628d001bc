"""What a sweep varies: the sweepable names of a spec, the variation table, and one
variation applied to the scenario (every part through ``set_params`` by leaf path; plants
through :meth:`AbstractPlant.with_params`)."""

from __future__ import annotations

import equinox as eqx
import numpy as np

from .._params import param_names, set_params
from .._sampling import transform
from .._schema import SpecError

__all__ = ["targets", "check_names", "variation_table", "apply_variation", "DERIVED"]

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
    axes = list(cfg.grid.values())
    S = cfg.samples
    cols = {}
    if axes:
        mesh = np.meshgrid(*axes, indexing="ij")
        for n, m in zip(cfg.grid, mesh):
            cols[n] = np.repeat(m.reshape(-1), S)
    G = int(np.prod([len(a) for a in axes], dtype=np.int64)) if axes else 1
    rng = np.random.default_rng(cfg.seed)
    for n, d in cfg.random.items():  # one independent stream per axis, in spec order
        r = np.random.default_rng(rng.integers(2**63))
        if d["dist"] == "normal":
            v = transform(d, None, r.standard_normal(S))
        else:
            v = transform(d, r.random(S), None)
        cols[n] = np.tile(v, G)  # the same draws at every grid point (common random numbers)
    return cols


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

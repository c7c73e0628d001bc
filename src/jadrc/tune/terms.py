"""The pieces of the tuning objective (:mod:`jadrc.tune.objective`) that are not the
simulation: a scenario as the objective holds it, the scenarios' tracking divisors at the
start point, and the host summary of a point's aux."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import numpy as np

from .._sampling import transform

__all__ = ["TuneScenario", "default_scenario", "sample_variations", "start_divisors",
           "summarize_aux"]


class TuneScenario(NamedTuple):
    name: str
    weight: float
    tracking: str
    kw: dict  # simulate keywords (no key)
    twin: bool
    noise: object
    keys: jax.Array  # (S,) PRNG keys, one per plant of the batch


def default_scenario(spec):
    """The one scenario of a spec built without a scenario list (``spec.sim_kwargs``)."""
    from types import SimpleNamespace

    return SimpleNamespace(name="scenario", weight=1.0, tracking=None,
                           sim_kwargs=spec.sim_kwargs)


def summarize_aux(aux):
    out = {"tracking": float(np.mean(aux["tracking"])), "noise": float(np.mean(aux["noise"])),
           "diverged": int(np.sum(aux["diverged"])), "effort": float(np.mean(aux["effort"]))}
    if "saturated" in aux:  # the batch's longest time at a limit, s
        out["saturated"] = float(np.max(np.asarray(aux["saturated"])))
    if "scenario_tracking" in aux:  # (S, n_scenarios): the batch mean of each scenario
        out["scenario_tracking"] = np.mean(np.asarray(aux["scenario_tracking"]), 0).tolist()
        out["scenario_noise"] = np.mean(np.asarray(aux["scenario_noise"]), 0).tolist()
        out["scenario_saturated"] = np.max(np.asarray(aux["scenario_saturated"]), 0).tolist()
    if "h2" in aux:
        out["h2"] = float(aux["h2"])
    if "robust_g" in aux:  # the worst relative violation of [tune.robustness] (0: all met)
        out["violation"] = float(max(0.0, float(np.max(np.asarray(aux["robust_g"])))))
    return out



def start_divisors(aux, names):
    """``(T, note)``: each scenario's tracking divisor from the aux of a block of start rows
    (the first row's plants on which no scenario diverged: the batch mean of the scenario's
    noise-free tracking measure), 1 where that is not a positive finite number; ``note`` is
    ``"start"`` and names those."""
    track = np.asarray(aux["scenario_tracking"][0], dtype=float)  # (S, n_scenarios)
    ok = ~np.asarray(aux["diverged"][0], dtype=bool)
    scale, bad = np.ones(len(names)), []
    for s, name in enumerate(names):
        v = float(np.mean(track[ok, s])) if ok.any() else math.nan
        if math.isfinite(v) and v > 0:
            scale[s] = v
        else:
            bad.append(name)
    return scale, "start" + (f" (1 for {', '.join(bad)}: no positive finite start value)"
                             if bad else "")


def sample_variations(cfg):
    """Plant parameter values (S each), seeded; the nominal plant when nothing varies."""
    S = cfg.robust.samples if cfg.robust.vary else 1
    key = jax.random.PRNGKey(cfg.seed)
    vals = {}
    for i, (name, d) in enumerate(sorted(cfg.robust.vary.items())):
        k = jax.random.fold_in(key, 1000 + i)
        if d["dist"] == "normal":
            vals[name] = transform(d, None, jax.random.normal(k, (S,)))
        else:
            vals[name] = transform(d, jax.random.uniform(k, (S,)), None)
    return S, vals

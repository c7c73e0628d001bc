"""Summaries of a sweep: statistics over the stable runs, the CSV table, grid maps, ranking."""

from __future__ import annotations

import io
import itertools
import math

import jax
import numpy as np

from .engine import SweepResult
from .stream import BINS_PER_DECADE

__all__ = ["summarize", "csv_text", "grid_map", "rank", "QUANTILES"]


QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def _stats(v, alpha):
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    k = max(1, int(math.ceil((1 - alpha) * v.size)))
    worst = np.sort(v)[-k:]
    q = np.quantile(v, QUANTILES)
    return {"mean": float(v.mean()), "std": float(v.std()),
            **{f"q{int(round(p * 100)):02d}": float(x) for p, x in zip(QUANTILES, q)},
            f"cvar{alpha:g}": float(worst.mean()), "worst": float(v.max()),
            "best": float(v.min())}


def summarize(res: SweepResult) -> dict:
    """Success rate and per-metric statistics over the stable variations."""
    cfg = res.config
    if res.stream is not None:
        c = res.stream.counts
        counts = {"stable": c["stable"], "success_rate": c["stable"] / max(res.size, 1),
                  "diverged": c["diverged"], "unstable_not_diverged": c["unstable_not_diverged"],
                  "settled": c["settled"], "settled_rate": c["settled"] / max(res.size, 1)}
    else:
        stable = ~res.unstable
        counts = {"stable": int(stable.sum()), "success_rate": float(stable.mean()),
                  "diverged": int(res.diverged.sum()),
                  "unstable_not_diverged": int((res.unstable & ~res.diverged).sum()),
                  "settled": int(res.settled.sum()), "settled_rate": float(res.settled.mean())}
    out = {
        "variations": res.size,
        **counts,
        "axes": {n: ({"grid": cfg.grid_scale[n], "min": float(cfg.grid[n].min()),
                      "max": float(cfg.grid[n].max()), "num": int(len(cfg.grid[n]))}
                     if n in cfg.grid else dict(cfg.random[n], samples=cfg.samples))
                 for n in cfg.names},
        "metrics_over_stable_runs": {},
        "throughput": {"plant_steps_per_s": res.plant_steps_per_s, "wall_s": res.wall_s,
                       "compile_s": res.compile_s, "steps_per_run": res.steps,
                       "simulations_per_variation": res.sims_per_run, "devices": res.devices,
                       "processes": res.processes, "chunk": res.chunk, "engine": res.engine,
                       "backend": jax.default_backend(), "jax": jax.__version__},
    }
    if res.stream is not None:
        out["store"] = "summary"
        out["quantiles_note"] = (f"quantiles from a histogram of {BINS_PER_DECADE} log bins per "
                                 f"decade: within {10 ** (1 / BINS_PER_DECADE) - 1:.1%}")
        out["metrics_over_stable_runs"] = res.stream.metric_stats(cfg.cvar_alpha, QUANTILES)
        return out
    for name, v in res.metrics.items():
        vv = v[stable]
        if vv.ndim == 2:
            out["metrics_over_stable_runs"][name] = [_stats(vv[:, j], cfg.cvar_alpha)
                                                     for j in range(vv.shape[1])]
        else:
            out["metrics_over_stable_runs"][name] = _stats(vv, cfg.cvar_alpha)
    return out


def csv_text(res: SweepResult) -> str:
    """One row per variation: index, parameters, metrics, diverged, unstable, t_diverged."""
    if res.stream is not None:
        raise ValueError("store = 'summary' keeps no rows: there is no variations table")
    cols = {"index": np.arange(res.size)}
    cols.update(res.params)
    for n, v in res.metrics.items():
        if v.ndim == 2:
            for j in range(v.shape[1]):
                cols[f"{n}_{j + 1}"] = v[:, j]
        else:
            cols[n] = v
    cols["diverged"] = res.diverged.astype(int)
    cols["unstable"] = res.unstable.astype(int)
    cols["settled"] = res.settled.astype(int)
    cols["t_diverged"] = res.t_diverged
    buf = io.StringIO()
    header = ",".join(cols)
    fmt = ["%d"] + ["%.9g"] * (len(cols) - 5) + ["%d", "%d", "%d", "%.9g"]
    np.savetxt(buf, np.column_stack([np.asarray(c, float) for c in cols.values()]), fmt=fmt,
               delimiter=",", header=header, comments="")
    return buf.getvalue()


def grid_map(res: SweepResult, a: str, b: str, metric: str):
    """Per cell of the ``(a, b)`` grid plane: the share of settled runs (stable and inside the
    settling band by ``settle_by`` of the horizon) and the median of ``metric`` over them (NaN
    where none), aggregated over every other axis and the samples."""
    cfg = res.config
    if res.stream is not None:
        if metric != cfg.rank_by or (a, b) not in res.stream.maps:
            raise ValueError(f"store = 'summary' keeps the heat maps of {cfg.heatmaps} in "
                             f"{cfg.rank_by} only")
        return res.stream.grid_map(a, b)
    va, vb = cfg.grid[a], cfg.grid[b]
    ia = np.searchsorted(va, res.params[a]) if np.all(np.diff(va) > 0) else \
        np.array([int(np.argmin(np.abs(va - x))) for x in res.params[a]])
    ib = np.searchsorted(vb, res.params[b]) if np.all(np.diff(vb) > 0) else \
        np.array([int(np.argmin(np.abs(vb - x))) for x in res.params[b]])
    stable = res.settled
    rate = np.zeros((len(va), len(vb)))
    med = np.full((len(va), len(vb)), np.nan)
    count = np.zeros((len(va), len(vb)))
    np.add.at(rate, (ia, ib), stable.astype(float))
    np.add.at(count, (ia, ib), 1.0)
    rate = rate / np.maximum(count, 1)
    m = res.metrics[metric]
    m = m if m.ndim == 1 else m.sum(axis=1)
    order = np.lexsort((ib, ia))
    for (i, j), grp in itertools.groupby(order, key=lambda k: (ia[k], ib[k])):
        g = [k for k in grp if stable[k]]
        if g:
            med[i, j] = float(np.median(m[g]))
    return va, vb, rate, med


def rank(res: SweepResult, k: int):
    """Indices of the ``k`` best settled runs and the ``k`` worst runs that did not diverge, by
    ``config.rank_by`` (summed over loops)."""
    if res.stream is not None:
        best, worst = res.stream.rank()
        return best[:k], worst[:k]
    m = res.metrics[res.config.rank_by]
    m = m if m.ndim == 1 else m.sum(axis=1)
    stable = np.flatnonzero(res.settled)
    alive = np.flatnonzero(~res.diverged)
    best = stable[np.argsort(m[stable], kind="stable")[:k]]
    worst = alive[np.argsort(-m[alive], kind="stable")[:k]]
    return best, worst

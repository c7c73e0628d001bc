"""The outputs of ``jadrc sweep``: the table, the summary, the extreme runs and the figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import files
from .run import SweepResult, trajectories
from .summary import csv_text, grid_map, rank, summarize

__all__ = ["write_sweep"]


def write_sweep(out, spec, res: SweepResult, *, csv: bool = True, figures: bool = True) -> dict:
    """Write ``variations.csv`` (``csv``), ``summary.json``, ``trajectories.npz`` of the k best
    and k worst runs, and (``figures``) the heat maps, histograms and extremes to ``out``;
    returns the summary."""
    out = Path(out)
    cfg = res.config
    summary = summarize(res)
    summary["spec"] = spec.source
    if csv:
        files.atomic_write_text(out / "variations.csv", csv_text(res))
    files.atomic_write_json(out / "summary.json", summary)
    k = cfg.trajectories
    idx = np.zeros(0, int)
    if k > 0:
        best, worst = rank(res, k)
        idx = np.concatenate([best, worst]).astype(int)
        if idx.size:
            sims = trajectories(spec, res, idx)
            files.atomic_savez(out / "trajectories.npz", index=idx, n_best=len(best),
                               t=np.asarray(sims.t)[0], y=np.asarray(sims.y),
                               u=np.asarray(sims.u), r=np.asarray(sims.r),
                               **{f"param_{n}": res.params[n][idx] for n in res.params})
    if figures:
        from ..io import plotting

        title = spec.raw.get("description", spec.source)
        for a, b in cfg.heatmaps:
            va, vb, rate, med = grid_map(res, a, b, cfg.rank_by)
            fig = plotting.plot_heatmap(va, vb, rate, med, a, b, cfg.rank_by,
                                        (cfg.grid_scale[a], cfg.grid_scale[b]), title)
            files.atomic_savefig(fig, out / f"heatmap_{a}_{b}.png", dpi=110)
        stable = ~res.unstable
        if stable.any():
            fig = plotting.plot_histograms(res.metrics, stable)
            files.atomic_savefig(fig, out / "histograms.png", dpi=110)
        if idx.size:
            fig = plotting.plot_extremes(sims, best, worst, res.params, title)
            files.atomic_savefig(fig, out / "extremes.png", dpi=110)
    return summary

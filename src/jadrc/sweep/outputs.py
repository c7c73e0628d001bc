"""The outputs of ``jadrc sweep``: the table, the summary, the extreme runs and the figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import files
from .engine import SweepResult, trajectories
from .summary import csv_text, grid_map, rank, summarize
from .variations import variation_rows

__all__ = ["write_sweep"]


def write_sweep(out, spec, res: SweepResult, *, csv: bool = True, figures: bool = True) -> dict:
    """Write ``variations.csv`` (``csv``), ``summary.json``, ``trajectories.npz`` of the k best
    and k worst runs, and (``figures``) the heat maps, histograms and extremes to ``out``;
    returns the summary.  With ``store = "summary"`` there is no table and no histogram figure
    (no rows are kept), and the heat maps show the mean where ``"all"`` shows the median."""
    out = Path(out)
    cfg = res.config
    summary_only = res.stream is not None
    summary = summarize(res)
    summary["spec"] = spec.source
    if csv and not summary_only:
        files.atomic_write_text(out / "variations.csv", csv_text(res))
    files.atomic_write_json(out / "summary.json", summary)
    k = cfg.trajectories
    idx = np.zeros(0, int)
    if k > 0:
        best, worst = rank(res, k)
        idx = np.concatenate([best, worst]).astype(int)
        if idx.size:
            sims = trajectories(spec, res, idx)
            rows = variation_rows(cfg, idx)
            params = {n: dict(zip(idx.tolist(), rows[:, j])) for j, n in enumerate(cfg.names)}
            files.atomic_savez(out / "trajectories.npz", index=idx, n_best=len(best),
                               t=np.asarray(sims.t)[0], y=np.asarray(sims.y),
                               u=np.asarray(sims.u), r=np.asarray(sims.r),
                               **{f"param_{n}": rows[:, j] for j, n in enumerate(cfg.names)})
    if figures:
        from ..io import plotting

        title = spec.raw.get("description", spec.source)
        for a, b in cfg.heatmaps:
            va, vb, rate, med = grid_map(res, a, b, cfg.rank_by)
            fig = plotting.plot_heatmap(va, vb, rate, med, a, b, cfg.rank_by,
                                        (cfg.grid_scale[a], cfg.grid_scale[b]), title,
                                        stat="mean" if summary_only else "median")
            files.atomic_savefig(fig, out / f"heatmap_{a}_{b}.png", dpi=110)
        if not summary_only and (~res.unstable).any():
            fig = plotting.plot_histograms(res.metrics, ~res.unstable)
            files.atomic_savefig(fig, out / "histograms.png", dpi=110)
        if idx.size:
            fig = plotting.plot_extremes(sims, best, worst, params, title)
            files.atomic_savefig(fig, out / "extremes.png", dpi=110)
    return summary

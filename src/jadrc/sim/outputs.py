"""The outputs of ``jadrc simulate``: trajectories, metrics and figures of one run."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import files
from ..io.reports import metrics_dict

__all__ = ["TRAJECTORIES", "write_simulation"]

TRAJECTORIES = ("t", "y", "y_meas", "u", "r", "x", "xhat", "f", "ext", "w")


def write_simulation(out, spec, res, wall_s: float, *, figures: bool = True) -> dict:
    """Write ``trajectories.npz``, ``metrics.json`` and (``figures``) ``response.png`` and
    ``estimation_errors.png`` of the run ``res`` of ``spec`` to ``out``; returns the metrics."""
    out = Path(out)
    arrays = {k: np.asarray(getattr(res, k)) for k in TRAJECTORIES}
    files.atomic_savez(out / "trajectories.npz", **arrays)
    m = metrics_dict(res.metrics)
    files.atomic_write_json(out / "metrics.json", {"spec": spec.source, "metrics": m,
                                                   "wall_s": wall_s})
    if figures:
        from ..io import plotting

        orders = getattr(spec.controller, "orders", None)
        title = spec.raw.get("description", spec.source)
        from ..control import PID

        pid = isinstance(spec.controller, PID)
        runs = {("PID" if pid else "LADRC") if orders is None else "DDC": res}
        figs = [("response.png", plotting.plot_response(runs, title=title))]
        # the error-based form estimates y - r, the transfer-function form and a PID have none
        if not pid and getattr(spec.controller, "form", "positional") in ("positional",
                                                                          "incremental"):
            figs.append(("estimation_errors.png",
                         plotting.plot_estimation_errors(runs, title=title, orders=orders)))
        for name, fig in figs:
            files.atomic_savefig(fig, out / name, dpi=110)
    return m

"""The outputs of ``jadrc simulate``: trajectories, metrics and figures of one run."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import files
from ..io.reports import metrics_dict

__all__ = ["TRAJECTORIES", "write_simulation"]

TRAJECTORIES = ("t", "y", "y_meas", "u", "r", "x", "xhat", "f", "ext", "w")


#: an output this many times the run's own scale (the largest |r|, |y(0)|, or 1) has run away
RUNAWAY = 1000.0


def runaway_output(arrays):
    """``(t, why)`` where the output first left :data:`RUNAWAY` times the run's scale (the
    largest reference magnitude, the initial output or 1), else None: a run that the plant's
    absolute divergence bound lets through (e.g. y at -1745 for a reference of 1)."""
    t, y, r = (np.asarray(arrays.get(k)) for k in ("t", "y", "r"))
    if y.size == 0 or r.size == 0 or y.shape[0] != t.shape[0]:
        return None
    y2 = y.reshape(y.shape[0], -1)
    scale = max(1.0, float(np.nanmax(np.abs(r))), float(np.nanmax(np.abs(y2[0]))))
    bad = ~(np.abs(y2) <= RUNAWAY * scale).all(axis=1)
    if not bad.any():
        return None
    k = int(np.argmax(bad))
    return float(t[k]), (f"the output left {RUNAWAY:g} x the run's scale ({scale:g}: the "
                         f"largest |r|, |y(0)| or 1) at t = {float(t[k]):.4g} s")


def write_simulation(out, spec, res, wall_s: float, *, figures: bool = True) -> dict:
    """Write ``trajectories.npz``, ``metrics.json`` and (``figures``) ``response.png`` and
    ``estimation_errors.png`` of the run ``res`` of ``spec`` to ``out``; returns the metrics."""
    out = Path(out)
    arrays = {k: np.asarray(getattr(res, k)) for k in TRAJECTORIES}
    files.atomic_savez(out / "trajectories.npz", **arrays)
    m = metrics_dict(res.metrics)
    if spec.sim_kwargs.get("noise") is not None and not spec.sim_kwargs.get("noise_twin"):
        # the noise-induced control needs a noise-free twin run, which simulate does not make
        for k in ("u_noise_var", "u_noise_tv"):
            if k in m:
                m[k] = None
        m["u_noise_note"] = ("u_noise_var and u_noise_tv need a noise-free twin run (the "
                             "tuner's noise cost makes one); u_var is the variance of u here")
    runaway = runaway_output(arrays)
    if runaway is not None and not m["diverged"]:
        m["diverged"], m["t_diverged"], m["diverged_reason"] = True, runaway[0], runaway[1]
    files.atomic_write_json(out / "metrics.json", {"spec": spec.source, "metrics": m,
                                                   "wall_s": wall_s})
    if figures:
        from ..io import plotting

        orders = getattr(spec.controller, "orders", None)
        title = spec.raw.get("description", spec.source)
        from ..control import PID

        pid = isinstance(spec.controller, PID)
        runs = {("PID" if pid else "LADRC") if orders is None else "DDC": res}
        unit = spec.plant.time_unit
        figs = [("response.png", plotting.plot_response(runs, title=title, time_unit=unit))]
        # the error-based form estimates y - r, the transfer-function form and a PID have none
        if not pid and getattr(spec.controller, "form", "positional") in ("positional",
                                                                          "incremental"):
            figs.append(("estimation_errors.png",
                         plotting.plot_estimation_errors(runs, title=title, orders=orders,
                                                        time_unit=unit)))
        for name, fig in figs:
            files.atomic_savefig(fig, out / name, dpi=110)
    return m

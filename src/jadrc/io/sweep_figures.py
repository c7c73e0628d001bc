"""Figures of a sweep: the heat map over a grid plane, the metrics' histograms, the best and
worst runs; units on every axis (:data:`KEY_UNITS`, :data:`METRIC_UNITS`).  Re-exported by
:mod:`jadrc.io.plotting`."""

from __future__ import annotations

import numpy as np

from ._figures import _finish, _subplots, _wrap

__all__ = ["plot_heatmap", "plot_histograms", "plot_extremes", "key_label", "KEY_UNITS",
           "METRIC_UNITS"]


def _edges(v, scale):
    v = np.asarray(v, float)
    if len(v) == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if scale == "log" else v[0] + np.array([-.5, .5])
    w = np.log(v) if scale == "log" else v
    mid = 0.5 * (w[1:] + w[:-1])
    e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
    return np.exp(e) if scale == "log" else e


def plot_heatmap(va, vb, rate, med, a, b, metric, scales=("linear", "linear"), title="",
                 stat="median"):
    """Two panels over the grid plane ``(a, b)``: the share of settled runs (stable and inside
    the settling band by the end) per cell and their ``stat`` (median, or mean) of ``metric``
    (log colour scale; white where none settled)."""
    from matplotlib.colors import LogNorm

    fig, axes = _subplots(1, 2, figsize=(11, 4.5))
    ea, eb = _edges(va, scales[0]), _edges(vb, scales[1])
    im = axes[0].pcolormesh(ea, eb, rate.T, cmap="RdYlGn", vmin=0, vmax=1, shading="flat")
    fig.colorbar(im, ax=axes[0], label="share of runs settled")
    axes[0].set_title("stable and settled")
    finite = med[np.isfinite(med) & (med > 0)]
    norm = LogNorm(vmin=finite.min(), vmax=finite.max()) if finite.size and \
        finite.max() > finite.min() else None
    im = axes[1].pcolormesh(ea, eb, np.ma.masked_invalid(med).T, cmap="viridis", norm=norm,
                            shading="flat")
    unit = METRIC_UNITS.get(metric)
    fig.colorbar(im, ax=axes[1], label=f"{stat} {metric}" + (f" ({unit})" if unit else "")
                 + ", settled runs")
    axes[1].set_title(metric)
    for ax in axes:
        ax.set_xlabel(key_label(a))
        ax.set_ylabel(key_label(b))
        if scales[0] == "log":
            ax.set_xscale("log")
        if scales[1] == "log":
            ax.set_yscale("log")
    if title:
        fig.suptitle(_wrap(title, fig))
    fig.tight_layout()
    return fig


#: the unit of a swept key's value, by its last part (``controller.wo``: ``wo``)
KEY_UNITS = {"wc": "rad/s", "wo": "rad/s", "wn": "rad/s", "bandwidth": "rad/s", "dt": "s",
             "t_final": "s", "dead_time": "s", "delay": "s", "time_constant": "s", "tau": "s",
             "tau1": "s", "tau2": "s", "T": "s", "input_delay": "samples",
             "rate_limit": "input units/s", "u_min": "input units", "u_max": "input units"}


def key_label(key: str) -> str:
    """An axis label for a swept key: the key and its unit where one is known
    (:data:`KEY_UNITS`; ``b0`` and ``k`` in the plant's units: output units / input units
    per s^n)."""
    leaf = str(key).rsplit(".", 1)[-1]
    unit = KEY_UNITS.get(leaf)
    if unit is None and leaf.startswith("b0"):
        unit = "plant units / s^n per input unit"
    return f"{key} ({unit})" if unit else str(key)


#: the unit of each sweep metric (:class:`jadrc.Metrics`): "output" and "control" are the
#: plant's output and input units, time in seconds
METRIC_UNITS = {
    "ise": "output² · s", "iae": "output · s", "itae": "output · s²", "max_abs_error": "output",
    "overshoot": "fraction of the step", "settling_time": "s", "final_error": "output",
    "effort": "control² · s", "total_variation": "control", "peak_u": "control",
    "time_saturated": "s", "u_var": "control²", "u_noise_var": "control²", "u_noise_tv": "control",
}


def plot_histograms(metrics: dict, stable, title=""):
    """Histogram of every metric over the stable runs, each with its unit (:data:`METRIC_UNITS`;
    summed over the loops of a MIMO plant): log-spaced bins for positive values that span a
    decade or more.  Each is drawn as one filled outline (``histtype="stepfilled"``): the same
    pixels as the default bars, which have no edges, but one artist instead of one per bin."""
    names = [n for n, v in metrics.items() if np.any(np.isfinite(np.asarray(v)[stable]))]
    cols = 3
    rows = max(1, -(-len(names) // cols))
    fig, axes = _subplots(rows, cols, figsize=(11, 2.6 * rows), squeeze=False)
    for ax, n in zip(axes.flat, names):
        v = np.asarray(metrics[n])[stable]
        v = (v.sum(axis=1) if v.ndim == 2 else v)
        v = v[np.isfinite(v)]
        pos = v[v > 0]
        # log bins where the values span a decade or more; below that a log axis has no decade
        # to label, and its minor-tick labels (2.3e-1, 2.4e-1, ...) run into each other
        if pos.size == v.size and v.size and pos.max() >= 10.0 * pos.min():
            ax.hist(v, bins=np.geomspace(pos.min(), pos.max(), 40), histtype="stepfilled")
            ax.set_xscale("log")
        else:
            ax.hist(v, bins=40, histtype="stepfilled")
        ax.set_title(n, fontsize=9)
        ax.set_xlabel(METRIC_UNITS.get(n, ""), fontsize=7, labelpad=1)
        ax.tick_params(which="both", labelsize=7)
        ax.xaxis.get_offset_text().set_fontsize(7)  # a linear axis's "1e-5"
    for ax in axes[:, 0]:
        ax.set_ylabel("runs", fontsize=8)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle(title or f"metrics over {int(np.sum(stable))} stable runs (output and control in "
                 "the plant's units)")
    fig.tight_layout()
    return fig


def plot_extremes(sims, best, worst, params, title=""):
    """Output and control of the k best (blue) and k worst (red) runs of a sweep; ``sims`` is a
    batched :class:`jadrc.SimResult` with the best runs first."""
    fig, axes = _subplots(2, 1, figsize=(7, 6), sharex=True)
    t = np.asarray(sims.t)[0]
    axes[0].plot(t, np.asarray(sims.r)[0, :, 0], "k--", lw=1, label="reference")
    k = len(best)
    for i, idx in enumerate(list(best) + list(worst)):
        color = "C0" if i < k else "C3"
        label = ", ".join(f"{n.split('.')[-1]}={params[n][idx]:.3g}" for n in params)
        axes[0].plot(t, np.asarray(sims.y)[i, :, 0], color=color, alpha=0.8,
                     label=("best: " if i < k else "worst: ") + label)
        axes[1].plot(t, np.asarray(sims.u)[i, :, 0], color=color, alpha=0.6)
    axes[0].set_ylabel("output")
    axes[1].set_ylabel("control signal")
    axes[1].set_xlabel("time (s)")
    return _finish(fig, axes, title, legend_size=6)

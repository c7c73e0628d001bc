"""Matplotlib figures of closed-loop runs, tuning and sweeps.

Figures are :class:`matplotlib.figure.Figure` objects made without pyplot (no global backend
choice, no window, nothing to close); save them with :func:`jadrc.io.files.atomic_savefig`.
"""

from __future__ import annotations

import numpy as np

from ._figures import _finish, _subplots, _wrap, close
from .sweep_figures import (  # noqa: F401  (re-exported: the sweep's figures)
    KEY_UNITS,
    METRIC_UNITS,
    key_label,
    plot_extremes,
    plot_heatmap,
    plot_histograms,
)

__all__ = ["plot_response", "plot_estimation_errors", "plot_loss", "plot_tradeoff", "plot_heatmap",
           "plot_histograms", "plot_extremes", "plot_step_fit", "plot_rate_loss", "plot_rate",
           "plot_robustness", "close"]


def _divergence(res, t):
    """``(keep, t_div)``: the samples to draw (up to the divergence; a frozen run would draw as a
    flat line that looks like a steady state) and the divergence time (None if healthy)."""
    m = getattr(res, "metrics", None)
    if m is None or not bool(np.any(np.asarray(m.diverged))):
        return slice(None), None
    t_div = float(np.asarray(m.t_diverged).ravel()[0])
    return t <= t_div, t_div


def _mark_divergence(axes, t_div, color, name, time_unit="s"):
    for ax in axes:
        ax.axvline(t_div, color=color, ls=":", lw=1.5)
    axes[0].annotate(f"{name} DIVERGED at t = {t_div:.4g} {time_unit}", xy=(t_div, 0.5),
                     xycoords=("data", "axes fraction"), color=color, rotation=90, ha="right",
                     va="center", fontsize=8)


def plot_response(results: dict, title: str = "", time_unit: str = "s"):
    """Output with reference, tracking error and control of one or more named runs (one column
    per loop for MIMO runs; ``time_unit``: the plant's ``time_unit``).  A run named ``"final"``
    (a tuning's answer) is drawn last in a heavier black line, labelled as the tuned
    controller, the others lighter.  A diverged run is
    drawn up to its divergence, marked by a dotted vertical line and a label."""
    first = next(iter(results.values()))
    m = np.asarray(first.y).shape[1]
    fig, axes = _subplots(3, m, figsize=(7 if m == 1 else 5.5 * m, 7), sharex=True,
                             squeeze=False)
    for j in range(m):
        ax = axes[:, j]
        ax[0].plot(first.t, np.asarray(first.r)[:, j], "k--", lw=1, label="reference")
        for i, (name, res) in enumerate(results.items()):
            t = np.asarray(res.t)
            keep, t_div = _divergence(res, t)
            final = name == "final" and len(results) > 1  # the tuned controller: on top
            label = "final (tuned)" if final else name
            label = label if t_div is None else f"{label} (diverged)"
            color = "k" if final else f"C{i}"
            style = dict(lw=2.2, zorder=5) if final else dict(lw=1.0, alpha=0.7) \
                if "final" in results else {}
            y, r, u = (np.asarray(a)[keep, j] for a in (res.y, res.r, res.u))
            ax[0].plot(t[keep], y, color=color, label=label, **style)
            ax[1].plot(t[keep], r - y, color=color, label=label, **style)
            ax[2].plot(t[keep], u, color=color, label=label, **style)
            if t_div is not None:
                _mark_divergence(ax, t_div, color, name, time_unit)
        sfx = f" {j + 1}" if m > 1 else ""
        ax[0].set_ylabel("output" + sfx + " (plant units)")
        ax[1].set_ylabel("error r - y" + sfx + " (plant units)")
        ax[2].set_ylabel("control signal" + sfx + " (input units)")
        ax[2].set_xlabel(f"time ({time_unit})")
    return _finish(fig, list(axes.T.ravel()), title, legend_size=8)


def estimate_labels(orders):
    """Names of the estimated quantities for loops of the given orders."""
    out = []
    for j, n in enumerate(orders):
        sfx = f"{j + 1}" if len(orders) > 1 else ""
        out += ([f"y{sfx}"] + [f"y{sfx}^({i})" if i > 1 else f"y{sfx}'" for i in range(1, n)]
                + [f"f{sfx}"])
    return out


def plot_estimation_errors(results: dict, title: str = "", orders=None, time_unit: str = "s"):
    """Errors of the ESO's estimates of y, its derivatives and f (Fig. 1 style); ``orders``:
    the loop orders of a multi-loop controller (its estimates are concatenated per loop)."""
    first = next(iter(results.values()))
    n_est = np.asarray(first.xhat).shape[1]
    labels = estimate_labels(orders if orders is not None else [n_est - 1])
    fig, axes = _subplots(n_est, 1, figsize=(7, 2.2 * n_est), sharex=True)
    for k, (name, res) in enumerate(results.items()):
        t = np.asarray(res.t)
        keep, t_div = _divergence(res, t)
        ext, xhat = np.asarray(res.ext)[keep], np.asarray(res.xhat)[keep]
        for i in range(n_est):
            axes[i].plot(t[keep], ext[:, i] - xhat[:, i], color=f"C{k}",
                         label=name if t_div is None else f"{name} (diverged)")
        if t_div is not None:
            _mark_divergence(list(axes), t_div, f"C{k}", name, time_unit)
    for i, ax in enumerate(axes):
        ax.set_ylabel(f"error of {labels[i]}")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel(f"time ({time_unit})")
    if title:
        fig.suptitle(_wrap(title, fig))
    fig.tight_layout()
    return fig


def plot_loss(result):
    """Cost per gradient iteration, best so far, and the baselines' costs."""
    fig, ax = _subplots(figsize=(7, 4))
    its = [h["iteration"] for h in result.history]
    costs = np.array([h["cost"] for h in result.history])
    stages = [h.get("stage", "gradient run") for h in result.history]
    names = list(dict.fromkeys(stages))
    labels = {"search": "global stage (best per generation)",
              "polish": "batched polish (best of the starts)", "slsqp": "SLSQP (local stage)",
              "lbfgs": "L-BFGS (local stage)"}
    for k, name in enumerate(names):  # each stage in its own colour, starts apart
        idx = [i for i, st in enumerate(stages) if st == name]
        runs = np.split(np.asarray(idx), np.where(np.diff(idx) != 1)[0] + 1)
        for j, run in enumerate(runs):
            ax.plot(np.asarray(its)[run], costs[run], ".-", color=f"C{k}",
                    label=labels.get(name, name) if j == 0 else None)
    if len(costs):
        ax.plot(its, np.minimum.accumulate(costs), "k-", lw=1, label="best so far")
    # baselines of the same cost (the hand tuning is often the start) share one line and label
    same = {}
    for name, b in result.baselines.items():
        if np.isfinite(b["cost"]):
            same.setdefault(float(b["cost"]), []).append(name)
    for i, (cost, group) in enumerate(same.items()):
        ax.axhline(cost, ls="--", lw=1, color=f"C{(i + len(names)) % 10}",
                   label=" = ".join(group))
    ax.set_yscale("log")
    ax.set_xlabel("iteration (a generation, a batched step or an optimizer iteration)"
                  if len(names) > 1 else "iteration")
    ax.set_ylabel("objective")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


def plot_tradeoff(result, skip_cost=None):
    """Tracking cost against noise-induced control measure of every evaluated candidate
    (candidates costing ``skip_cost`` or more, e.g. the divergence penalty, are left out)."""
    fig, ax = _subplots(figsize=(6.5, 5))
    styles = {"gradient": ("C0", "o"), "random": ("C7", "."), "rule": ("C2", "^"),
              "nelder_mead": ("C3", "s"), "hand": ("C1", "*"), "search": ("C8", "."),
              "polish": ("C4", "o"), "cmaes": ("C6", "d")}
    seen = set()
    for method, _params, cost, tracking, noise in result.evaluated:
        if not (np.isfinite(tracking) and np.isfinite(noise)) or (
                skip_cost is not None and cost >= skip_cost):
            continue
        color, marker = styles.get(method, ("C9", "x"))
        ax.scatter(noise, tracking, c=color, marker=marker, s=14 if marker == "." else 28,
                   alpha=0.7, label=None if method in seen else method)
        seen.add(method)
    for name, d, marker in (("initial", result.initial, "P"), ("final", result.final, "D")):
        ax.scatter(d["noise"], d["tracking"], c="k", marker=marker, s=70, label=name)
    if "hand_tuned" in result.baselines:
        h = result.baselines["hand_tuned"]
        ax.scatter(h["noise"], h["tracking"], c="C1", marker="*", s=160, label="hand tuned")
    ax.set_xscale("symlog", linthresh=1e-4)
    ax.set_xlabel("noise-induced control measure")
    ax.set_ylabel("tracking cost")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_step_fit(t, y, model):
    """A measured step response and the fitted PTn model (:class:`StepModel`)."""
    fig, ax = _subplots(figsize=(7, 3.5))
    ax.plot(t, y, label="measured y")
    ax.plot(t, model.level + model.response(t), "--", label=f"fitted PT{model.order}")
    ax.set_xlabel("t")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_process_fit(t, u, y, fit):
    """The record, the fitted models (the chosen one bold), the chosen model's residual and
    the input (:class:`~jadrc.analysis.process_id.ProcessFit`)."""
    t = np.asarray(t, dtype=float)
    fig, (ax, ar, au) = _subplots(3, 1, figsize=(7, 6.5), sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1.3, 1.3]})
    ax.plot(t, y, color="0.6", lw=0.8, label="measured y")
    best = fit.best
    for kind, m in sorted(fit.candidates.items(), key=lambda kv: kv[1].bic):
        ym = m.output(u, fit.dt)
        chosen = m is best
        ax.plot(t, ym, lw=2.0 if chosen else 1.0, ls="-" if chosen else "--",
                label=f"{kind}{' (chosen)' if chosen else ''}: {m.describe()}, "
                      f"fit {m.fit_fraction:.1%}")
        if chosen:
            ar.plot(t, np.asarray(y) - ym, lw=0.7, color="C3")
    ar.axhline(0.0, color="k", lw=0.6)
    for s in (2, -2):
        ar.axhline(s * best.noise_std, color="k", lw=0.6, ls=":")
    ax.set(ylabel="y (output units)", title=f"step-test fit: {best.kind} chosen by BIC")
    ar.set(ylabel="residual")
    au.step(t, u, where="post", color="C2")
    au.set(xlabel="t (s)", ylabel="u (input units)")
    ax.legend(fontsize=7)
    for a in (ax, ar, au):
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_rate_loss(history):
    """The mean-square rate error over the rate tuner's iterations."""
    fig, ax = _subplots(figsize=(6, 3.5))
    ax.semilogy([h["cost"] if h["cost"] is not None else float("nan") for h in history],
                marker=".")
    ax.set(xlabel="iteration", ylabel="mean-square rate error (rad/s)^2")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_rate(runs: dict, t_rate, title=""):
    """Rate estimates ``{name: GyroResult}`` against the actual rate, and their errors after
    ``t_rate`` (s)."""
    fig, (ax, ax2) = _subplots(2, 1, figsize=(7, 6), sharex=True)
    for i, (name, r) in enumerate(runs.items()):
        t = np.asarray(r.t)
        if i == 0:
            ax.plot(t * 1e3, np.asarray(r.omega), "k", lw=1.2, label="actual")
        ax.plot(t * 1e3, np.asarray(r.omega_hat), lw=0.8, label=f"estimate, {name}")
        late = t >= t_rate
        ax2.plot(t[late] * 1e3, np.asarray(r.omega_hat - r.omega)[late], lw=0.8, label=name)
    ax.set(ylabel="Omega (rad/s)", title=title)
    ax2.set(xlabel="time (ms)", ylabel="estimate - actual (rad/s)")
    for a in (ax, ax2):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_robustness(loops: dict, title: str = "", ms_bound: float = 2.0,
                    bound_label: str = "usual upper limit"):
    """|S| and |T| over frequency and the Nyquist plot of ``L`` for named
    :class:`~jadrc.analysis.LoopAnalysis` loops (the last is drawn on top), with the
    ``ms_bound`` line and its circle (|1 + L| >= 1/Ms) around -1."""
    fig, axes = _subplots(1, 3, figsize=(15, 4.6))
    names = list(loops)
    for i, name in enumerate(names):
        la = loops[name]
        w, L = np.asarray(la.omega), np.asarray(la.L)
        S = np.abs(1.0 / (1.0 + L))
        T = np.abs(L / (1.0 + L))
        top = i == len(names) - 1
        kw = dict(color=f"C{i}", lw=2.2 if top else 1.2, zorder=3 if top else 2,
                  label=f"{name} (Ms {la.Ms:.2f})")
        axes[0].loglog(w, S, **kw)
        axes[1].loglog(w, T, **kw)
        axes[2].plot(L.real, L.imag, **kw)
        axes[2].plot(L.real, -L.imag, color=f"C{i}", lw=0.8, ls=":", zorder=1)
    for ax in axes[:2]:
        ax.axhline(ms_bound, color="k", ls="--", lw=1, label=f"{ms_bound:g} ({bound_label})")
        ax.set_xlabel("frequency (rad/s)")
        # from -60 dB up: the peaks and the bound fill the axis (|T| falls to 1e-9 at the
        # Nyquist frequency, which squeezed them into the top of nine decades)
        lo, hi = ax.get_ylim()
        ax.set_ylim(max(lo, 1e-3), hi)
    axes[0].set_ylabel("|S(jw)| (sensitivity, -)")
    axes[1].set_ylabel("|T(jw)| (complementary sensitivity, -)")
    th = np.linspace(0, 2 * np.pi, 200)
    axes[2].plot(-1 + np.cos(th) / ms_bound, np.sin(th) / ms_bound, "k--", lw=1,
                 label=f"Ms = {ms_bound:g} circle")
    axes[2].plot([-1], [0], "k+", ms=10)
    axes[2].set_xlim(-4, 2)
    axes[2].set_ylim(-3, 3)
    axes[2].set_aspect("equal")
    axes[2].set_xlabel("Re L (-)")
    axes[2].set_ylabel("Im L (-)")
    axes[2].set_title("Nyquist (w >= 0 solid)")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
    # |S| is small far below the bandwidth (integral action): the upper left is empty
    axes[0].legend(loc="upper left", fontsize=7)
    axes[2].legend(loc="lower left", fontsize=7)
    if title:
        fig.suptitle(_wrap(title, fig))
    fig.tight_layout()
    return fig

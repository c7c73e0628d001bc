"""Matplotlib figures of closed-loop runs (non-interactive backend)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_response", "plot_estimation_errors"]


def plot_response(results: dict, title: str = ""):
    """Output with reference, tracking error and control of one or more named runs."""
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    first = next(iter(results.values()))
    axes[0].plot(first.t, np.asarray(first.r)[:, 0], "k--", lw=1, label="reference")
    for name, res in results.items():
        t = np.asarray(res.t)
        axes[0].plot(t, np.asarray(res.y)[:, 0], label=name)
        axes[1].plot(t, np.asarray(res.r)[:, 0] - np.asarray(res.y)[:, 0], label=name)
        axes[2].plot(t, np.asarray(res.u)[:, 0], label=name)
    axes[0].set_ylabel("output")
    axes[1].set_ylabel("tracking error")
    axes[2].set_ylabel("control signal")
    axes[2].set_xlabel("time (s)")
    axes[0].legend(loc="best", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_estimation_errors(results: dict, title: str = ""):
    """Errors of the ESO's estimates of y, its derivatives and f (Fig. 1 style)."""
    first = next(iter(results.values()))
    n_est = np.asarray(first.xhat).shape[1]
    labels = ["y"] + [f"y^({i})" if i > 1 else "y'" for i in range(1, n_est - 1)] + ["f"]
    fig, axes = plt.subplots(n_est, 1, figsize=(7, 2.2 * n_est), sharex=True)
    for name, res in results.items():
        t = np.asarray(res.t)
        ext, xhat = np.asarray(res.ext), np.asarray(res.xhat)
        for i in range(n_est):
            axes[i].plot(t, ext[:, i] - xhat[:, i], label=name)
    for i, ax in enumerate(axes):
        ax.set_ylabel(f"error of {labels[i]}")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time (s)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def close(fig):
    plt.close(fig)


def plot_loss(result):
    """Cost per gradient iteration, best so far, and the baselines' costs."""
    fig, ax = plt.subplots(figsize=(7, 4))
    its = [h["iteration"] for h in result.history]
    costs = np.array([h["cost"] for h in result.history])
    ax.plot(its, costs, ".-", label="gradient run")
    if len(costs):
        ax.plot(its, np.minimum.accumulate(costs), "k-", lw=1, label="best so far")
    for i, (name, b) in enumerate(result.baselines.items()):
        if np.isfinite(b["cost"]):
            ax.axhline(b["cost"], ls="--", lw=1, color=f"C{(i + 1) % 10}", label=name)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("objective")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


def plot_tradeoff(result, skip_cost=None):
    """Tracking cost against noise-induced control measure of every evaluated candidate
    (candidates costing ``skip_cost`` or more, e.g. the divergence penalty, are left out)."""
    fig, ax = plt.subplots(figsize=(6.5, 5))
    styles = {"gradient": ("C0", "o"), "random": ("C7", "."), "rule": ("C2", "^"),
              "nelder_mead": ("C3", "s"), "hand": ("C1", "*")}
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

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

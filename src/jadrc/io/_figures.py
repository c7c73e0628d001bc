"""The figure helpers of :mod:`jadrc.io.plotting` and :mod:`jadrc.io.sweep_figures`: figures
without pyplot, wrapped titles, legends, grids and a tight layout."""

from __future__ import annotations

from matplotlib.figure import Figure


def _wrap(title, fig):
    """``title`` broken into lines that fit the figure's width (about 11 characters per inch
    at the default title size): a long spec description is not clipped."""
    import textwrap

    width = max(30, int(fig.get_figwidth() * 11))
    return "\n".join(textwrap.wrap(str(title), width)) if len(str(title)) > width else title


def _finish(fig, axes, title, legend_size):
    """Legend on the first axes, light grids, the title, a tight layout."""
    axes[0].legend(loc="best", fontsize=legend_size)
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(_wrap(title, fig))
    fig.tight_layout()
    return fig


def _subplots(*args, figsize=None, **kw):
    """``plt.subplots`` without pyplot: ``(fig, axes)``."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kw)


def close(fig):
    """Release a figure's artists (figures here are not registered with pyplot)."""
    fig.clear()

"""A sweep's summary reduced online, chunk by chunk (``[sweep] store = "summary"``).

With ``store = "all"`` (the default) every variation's parameters and metrics are kept and
written to ``variations.csv``: O(N) host memory (about 0.7 GB at 10^6 variations).  With
``store = "summary"`` each chunk's results are folded into this object and dropped, so the
memory is O(chunk) whatever the number of variations; what is kept is what ``summary.json``,
the heat maps and the extreme runs need:

* the counts (stable, diverged, unstable without diverging, settled);
* per metric (per loop) over the stable runs: count, mean and standard deviation (Chan's
  parallel update, exact), best and worst (exact), and a histogram with 64 log-spaced bins per
  decade from 1e-15 to 1e15 (plus a zero bin and the two overflow bins) holding the count and the
  sum of the values in each bin: the quantiles are read off it to within one bin (3.7 %
  relative), CVaR to within the part of one bin;
* the k best settled and k worst non-diverged variations by ``rank_by`` (exact, the same as
  :func:`jadrc.sweep.rank`);
* per cell of each heat-map plane: the runs, the settled runs and the sum of ``rank_by`` over
  them (the map shows the *mean* over the settled runs where ``store = "all"`` shows the median).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["SweepStream", "BINS_PER_DECADE"]

BINS_PER_DECADE = 64
_LO, _HI = -15, 15
_EDGES = 10.0 ** np.linspace(_LO, _HI, (_HI - _LO) * BINS_PER_DECADE + 1)
_NB = _EDGES.size + 2  # [0] zero and below 1e-15, [1..] the log bins, [-1] above 1e15


def _bin(v):
    return np.where(v <= _EDGES[0], 0, np.searchsorted(_EDGES, v, side="right"))


class _Column:
    """The online statistics of one metric column over the stable runs."""

    def __init__(self):
        self.n = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.lo = math.inf
        self.hi = -math.inf
        self.count = np.zeros(_NB, np.int64)
        self.sum = np.zeros(_NB)

    def add(self, v):
        v = np.asarray(v, float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return
        nb, mb = v.size, float(v.mean())
        m2b = float(((v - mb) ** 2).sum())
        n = self.n + nb
        d = mb - self.mean
        self.mean += d * nb / n
        self.m2 += m2b + d * d * self.n * nb / n
        self.n = n
        self.lo, self.hi = min(self.lo, float(v.min())), max(self.hi, float(v.max()))
        b = _bin(np.maximum(v, 0.0))
        np.add.at(self.count, b, 1)
        np.add.at(self.sum, b, v)

    def quantile(self, p):
        """The value below which a fraction ``p`` of the runs lie, to within its bin (the bin's
        geometric interpolation; exact at the extremes)."""
        target = p * (self.n - 1)
        cum = np.cumsum(self.count)
        b = int(np.searchsorted(cum, target, side="right"))
        if b == 0:
            return max(self.lo, 0.0) if self.lo <= _EDGES[0] else self.lo
        if b >= _NB - 1:
            return self.hi
        lo_e, hi_e = max(_EDGES[b - 1], self.lo), min(_EDGES[b], self.hi)
        before = cum[b - 1] if b else 0
        frac = (target - before + 0.5) / max(self.count[b], 1)
        frac = min(max(frac, 0.0), 1.0)
        if lo_e <= 0 or hi_e <= lo_e:
            return float(hi_e)
        return float(lo_e * (hi_e / lo_e) ** frac)

    def cvar(self, alpha):
        """Mean of the worst ``ceil((1 - alpha) n)`` values (whole bins exact, the last bin's
        part at its mean)."""
        k = max(1, int(math.ceil((1 - alpha) * self.n)))
        total, left = 0.0, k
        for b in range(_NB - 1, -1, -1):
            c = int(self.count[b])
            if c == 0:
                continue
            take = min(c, left)
            total += self.sum[b] * take / c
            left -= take
            if left == 0:
                break
        return total / k

    def stats(self, alpha, quantiles):
        if self.n == 0:
            return None
        return {"mean": self.mean, "std": math.sqrt(self.m2 / self.n),
                **{f"q{int(round(p * 100)):02d}": self.quantile(p) for p in quantiles},
                f"cvar{alpha:g}": self.cvar(alpha), "worst": self.hi, "best": self.lo}


class SweepStream:
    """The online summary of a sweep (see the module): :meth:`add` each chunk."""

    def __init__(self, cfg, metric_names, k):
        self.cfg = cfg
        self.k = k
        self.N = 0
        self.counts = {"stable": 0, "diverged": 0, "unstable_not_diverged": 0, "settled": 0}
        self.columns = {name: None for name in metric_names}
        self.best = (np.zeros(0), np.zeros(0, np.int64))
        self.worst = (np.zeros(0), np.zeros(0, np.int64))
        self.maps = {}
        for a, b in cfg.heatmaps:
            shape = (len(cfg.grid[a]), len(cfg.grid[b]))
            self.maps[(a, b)] = (np.zeros(shape), np.zeros(shape), np.zeros(shape))

    def _keep(self, cur, vals, idx, sign):
        v = np.concatenate([cur[0], sign * vals])
        i = np.concatenate([cur[1], idx])
        order = np.lexsort((i, v))[: self.k]  # by value, ties by the lower index
        return v[order], i[order]

    def add(self, idx, metrics, unstable, settled, diverged):
        """Fold one chunk in: ``idx`` the variations' indices, ``metrics`` name -> (n,) or
        (n, m), and the flags."""
        idx = np.asarray(idx, np.int64)
        stable = ~np.asarray(unstable)
        settled = np.asarray(settled)
        diverged = np.asarray(diverged)
        self.N += idx.size
        self.counts["stable"] += int(stable.sum())
        self.counts["diverged"] += int(diverged.sum())
        self.counts["unstable_not_diverged"] += int((~stable & ~diverged).sum())
        self.counts["settled"] += int(settled.sum())
        for name, v in metrics.items():
            v = np.asarray(v)
            cols = v.shape[1] if v.ndim == 2 else None
            if self.columns[name] is None:
                self.columns[name] = [_Column() for _ in range(cols or 1)]
            for j, col in enumerate(self.columns[name]):
                col.add((v[:, j] if cols else v)[stable])
        m = np.asarray(metrics[self.cfg.rank_by])
        m = m if m.ndim == 1 else m.sum(axis=1)
        if self.k > 0:
            self.best = self._keep(self.best, m[settled], idx[settled], 1.0)
            alive = ~diverged
            self.worst = self._keep(self.worst, m[alive], idx[alive], -1.0)
        if self.maps:
            S = self.cfg.samples
            sub = np.unravel_index(idx // S, tuple(len(a) for a in self.cfg.grid.values()))
            pos = dict(zip(self.cfg.grid, sub))
            for (a, b), (count, good, total) in self.maps.items():
                cell = (pos[a], pos[b])
                np.add.at(count, cell, 1.0)
                np.add.at(good, cell, settled.astype(float))
                np.add.at(total, cell, np.where(settled, m, 0.0))

    # -- what the outputs read
    def rank(self):
        return self.best[1].copy(), self.worst[1].copy()

    def grid_map(self, a, b):
        count, good, total = self.maps[(a, b)]
        rate = good / np.maximum(count, 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(good > 0, total / np.maximum(good, 1), np.nan)
        return self.cfg.grid[a], self.cfg.grid[b], rate, mean

    def metric_stats(self, alpha, quantiles):
        out = {}
        for name, cols in self.columns.items():
            if cols is None:
                out[name] = None
                continue
            st = [c.stats(alpha, quantiles) for c in cols]
            out[name] = st if len(cols) > 1 else st[0]
        return out

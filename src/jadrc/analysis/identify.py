"""Identification from a measured step response: :func:`identify_step` fits
``K exp(-L s) / (T s + 1)^n`` to ``(t, u, y)`` (e.g. from :func:`load_step_csv`) and returns
``b0 = K / T^n``, the high-frequency gain of the fitted model (``y^(n) = (K / T^n) u + ...``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._validate import check_positive_int
from .design import _ptn_step

__all__ = ["identify_step", "StepModel", "load_step_csv", "suggest_controller", "model_dict",
           "write_identify"]


@dataclass(frozen=True)
class StepModel:
    """A fitted ``K exp(-L s) / (T s + 1)^n`` and the ADRC input gain ``b0 = K / T^n``."""

    order: int
    b0: float
    gain: float
    time_constant: float
    delay: float
    step_time: float
    step_size: float
    level: float  # output before the step
    rms_residual: float
    fit_fraction: float  # 1 - ||residual|| / ||y - mean(y)||

    def response(self, t):
        """The fitted output change at times ``t`` (relative to the pre-step level)."""
        tau = (np.asarray(t, dtype=float) - self.step_time - self.delay) / self.time_constant
        return self.gain * self.step_size * _ptn_step(tau, self.order)


def identify_step(t, u, y, order, *, delay=True):
    """Fit a PTn model to a step response and return :class:`StepModel` (``.b0`` for ADRC).

    ``t``, ``u``, ``y``: equal-length samples; ``u`` must contain one step (its largest jump is
    taken as the step) with the plant at rest before it.  ``order`` is the ADRC order ``n`` the
    model is fitted with.  ``delay=False`` fixes the dead time ``L`` at 0.  The fit is a
    least-squares search over ``(T, L)`` with ``K`` solved linearly, refined on finer grids.
    """
    n = check_positive_int("order", order)
    t, u, y = (np.asarray(a, dtype=float).reshape(-1) for a in (t, u, y))
    if not (t.size == u.size == y.size) or t.size < 10:
        raise ValueError(f"t, u and y must have equal lengths of at least 10 samples, got "
                         f"{t.size}, {u.size}, {y.size}")
    if not (np.isfinite(t).all() and np.isfinite(u).all() and np.isfinite(y).all()):
        raise ValueError("t, u and y must be finite (no NaN or inf)")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t must be strictly increasing")
    jumps = np.diff(u)
    i = int(np.argmax(np.abs(jumps)))
    du = jumps[i]
    if abs(du) <= 1e-12 * max(1.0, np.abs(u).max()):
        raise ValueError("u contains no step")
    ts = t[i + 1]
    pre = t < ts
    y0 = float(np.mean(y[pre][-max(1, pre.sum() // 4):])) if pre.any() else float(y[0])
    dy = y - y0
    span = t[-1] - ts
    if span <= 0:
        raise ValueError("the record ends at the step: no response to fit")
    dtmin = float(np.min(np.diff(t)))

    def sse_and_k(T, L):
        phi = du * _ptn_step((t - ts - L) / T, n)
        den = float(phi @ phi)
        if den <= 0:
            return np.inf, 0.0
        K = float(phi @ dy) / den
        r = dy - K * phi
        return float(r @ r), K

    Ts = np.geomspace(max(dtmin / 4, span * 1e-4), span * 2, 60)
    Ls = np.linspace(0.0, 0.6 * span, 61) if delay else np.zeros(1)
    best = (np.inf, None, None, None)
    width = 1.5
    for _ in range(8):
        for T in Ts:
            for L in Ls:
                e, K = sse_and_k(T, L)
                if e < best[0]:
                    best = (e, T, L, K)
        _, T0, L0, _ = best
        Ts = np.geomspace(T0 / width, T0 * width, 31)
        width = width ** 0.3
        if delay:
            dl = max(Ls[1] - Ls[0], dtmin) if Ls.size > 1 else dtmin
            Ls = np.linspace(max(0.0, L0 - 2 * dl), L0 + 2 * dl, 21)
    e, T, L, K = best
    resid = math.sqrt(e / t.size)
    tot = float(np.linalg.norm(dy - dy.mean()))
    return StepModel(order=n, b0=K / T**n, gain=K, time_constant=float(T), delay=float(L),
                     step_time=float(ts), step_size=float(du), level=y0, rms_residual=resid,
                     fit_fraction=1.0 - math.sqrt(e) / tot if tot > 0 else 0.0)


def load_step_csv(path):
    """``(t, u, y)`` from a CSV with a header naming the columns ``t`` (or ``time``), ``u`` and
    ``y`` (any order, other columns ignored).  The delimiter (``,``, ``;``, tab or spaces) is
    detected; an empty file, a missing column or a cell that is not a finite number is an error
    naming the row and column."""
    import csv

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no such file: {p}")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a text (UTF-8) CSV file") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{p}: the file is empty; expected a header row naming t, u, y and "
                         "one row per sample")
    try:
        dialect = csv.Sniffer().sniff(lines[0], delimiters=",;\t ")
        delim = dialect.delimiter
    except csv.Error:
        delim = ","
    rows = list(csv.reader(lines, delimiter=delim, skipinitialspace=True))
    header = [h.strip() for h in rows[0]]
    names = {h.lower(): i for i, h in enumerate(header)}
    tcol = names.get("t", names.get("time"))
    missing = [c for c, v in (("t (or time)", tcol), ("u", names.get("u")),
                              ("y", names.get("y"))) if v is None]
    if missing:
        raise ValueError(f"{p}: missing column(s) {', '.join(missing)}; the header row has "
                         f"{', '.join(repr(h) for h in header) or 'no names'} (delimiter "
                         f"{delim!r}; a CSV with a header row naming t, u, y is expected)")
    cols = {"t": tcol, "u": names["u"], "y": names["y"]}
    if len(rows) < 2:
        raise ValueError(f"{p}: only a header row, no samples")
    out = {k: np.empty(len(rows) - 1) for k in cols}
    for r, row in enumerate(rows[1:], start=2):
        for k, c in cols.items():
            cell = row[c].strip() if c < len(row) else ""
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise ValueError(f"{p}: row {r}, column {header[c]!r}: must be a finite number, "
                                 f"got {cell!r}")
            out[k][r - 2] = v
    return out["t"], out["u"], out["y"]


def suggest_controller(model: StepModel, settling_time=None, wo_ratio=5.0):
    """A starting ``[controller]`` for the fitted ``model``: ``wc`` from a settling time
    (default: a closed loop about 3x faster than the fitted open loop's rise,
    ``2 n T + 4 L``) and ``wo = wo_ratio wc``.  Returns ``(values, toml_block)``."""
    from .design import wc_from_settling_time, wo_from_ratio

    ts = settling_time
    if ts is None:
        ts = 2.0 * model.order * model.time_constant + 4.0 * model.delay
    wc = wc_from_settling_time(ts, model.order)
    wo = wo_from_ratio(wc, wo_ratio)
    block = (f"[controller]\norder = {model.order}\nb0 = {model.b0:.6g}\nwc = {wc:.6g}"
             f"   # settling time {ts:.4g} s (2 % band)\nwo = {wo:.6g}   # {wo_ratio:g} x wc")
    if model.delay > 0 and math.isfinite(model.delay):
        block += (f"\n# the fit found a dead time of {model.delay:.4g} s: consider "
                  f"input_delay (plant and controller) or a slower wc")
    return {"settling_time": ts, "wc": wc, "wo": wo}, block


def model_dict(model: StepModel, data="") -> dict:
    """The fitted model as a JSON-ready dict (``identify.json``)."""
    return {"data": str(data), "order": model.order, "b0": model.b0, "K": model.gain,
            "T": model.time_constant, "L": model.delay, "step_time": model.step_time,
            "step_size": model.step_size, "rms_residual": model.rms_residual,
            "fit_fraction": model.fit_fraction}


def write_identify(out, t, y, model: StepModel, result: dict, block: str, *, figures=True):
    """Write ``identify.json``, ``controller.toml`` and (``figures``) ``fit.png`` to ``out``."""
    from ..io import files

    out = Path(out)
    files.atomic_write_json(out / "identify.json", result)
    files.atomic_write_text(out / "controller.toml", block + "\n")
    if figures:
        from ..io import plotting

        files.atomic_savefig(plotting.plot_step_fit(t, y, model), out / "fit.png", dpi=110)

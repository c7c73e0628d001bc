"""Identification from a measured step response: :func:`identify_step` fits
``K exp(-L s) / (T s + 1)^n`` to ``(t, u, y)`` (e.g. from :func:`load_step_csv`) and returns
``b0 = K / T^n``, the high-frequency gain of the fitted model (``y^(n) = (K / T^n) u + ...``)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._validate import check_positive_int
from .design import _ptn_step
from .process_id import check_record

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
    t, u, y = check_record(t, u, y)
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


def load_step_csv(path, *, dt=None, columns=None):
    """``(t, u, y)`` from a logger CSV.

    The delimiter (``,``, ``;``, tab or spaces) is sniffed; ``#`` lines are comments.  With a
    header row the columns are found by name: ``t`` (or ``time``), ``u`` and ``y`` (any order,
    other columns ignored); without one (the first row is all numbers) by position: ``t, u, y``
    (three or more columns) or ``u, y`` (two; then ``dt`` is needed).  ``columns``: three names
    or 1-based numbers ``(t, u, y)`` for other layouts (``t`` may be ``None``).  ``dt``: the
    sample time in seconds when the time column is a sample index (``t = (k - k_0) dt``) or
    absent.  An empty file, a missing column or a cell that is not a finite number is an error
    naming the row and column."""
    import csv

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no such file: {p}")
    if dt is not None and not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"--dt must be a positive sample time in seconds, got {dt}")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a text (UTF-8) CSV file") from None
    numbered = [(i + 1, ln) for i, ln in enumerate(text.splitlines())
                if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        raise ValueError(f"{p}: the file is empty; expected a header row naming t, u, y and "
                         "one row per sample")
    lines = [ln for _, ln in numbered]
    try:
        delim = csv.Sniffer().sniff(lines[0] if len(lines) == 1 else "\n".join(lines[:5]),
                                    delimiters=",;\t ").delimiter
    except csv.Error:
        delim = ","
    rows = list(csv.reader(lines, delimiter=delim, skipinitialspace=True))

    def number(cell):
        try:
            return float(cell)
        except ValueError:
            return None

    has_header = any(number(c.strip()) is None for c in rows[0] if c.strip())
    header = [h.strip() for h in rows[0]] if has_header else \
        [f"column {i + 1}" for i in range(len(rows[0]))]
    names = {h.lower(): i for i, h in enumerate(header)} if has_header else {}

    def col(spec, what):
        if spec is None:
            return None
        s = str(spec).strip()
        if s.isdigit():
            i = int(s) - 1
            if not 0 <= i < len(header):
                raise ValueError(f"{p}: --columns: {what} column {s} does not exist (the file "
                                 f"has {len(header)} columns)")
            return i
        if s.lower() not in names:
            raise ValueError(f"{p}: --columns: no column named {s!r} for {what}; the header "
                             f"has {', '.join(repr(h) for h in header)}")
        return names[s.lower()]

    if columns is not None:
        if len(columns) != 3:
            raise ValueError(f"--columns needs three entries t,u,y (names or 1-based numbers; "
                             f"t may be '-' when there is none), got {list(columns)}")
        tcol = None if str(columns[0]).strip() in ("-", "", "None") else col(columns[0], "t")
        ucol, ycol = col(columns[1], "u"), col(columns[2], "y")
    elif has_header:
        tcol = names.get("t", names.get("time"))
        ucol, ycol = names.get("u"), names.get("y")
        missing = [c for c, v in (("t (or time)", tcol if dt is None else 0), ("u", ucol),
                                  ("y", ycol)) if v is None]
        if missing:
            raise ValueError(f"{p}: missing column(s) {', '.join(missing)}; the header row has "
                             f"{', '.join(repr(h) for h in header) or 'no names'} (delimiter "
                             f"{delim!r}; name the columns t, u, y, or give --columns)")
    else:
        ncol = len(rows[0])
        if ncol >= 3:
            tcol, ucol, ycol = 0, 1, 2
        elif ncol == 2:
            if dt is None:
                raise ValueError(f"{p}: two columns and no header: read as u, y, which needs "
                                 "the sample time --dt")
            tcol, ucol, ycol = None, 0, 1
        else:
            raise ValueError(f"{p}: one column; expected t, u, y (or u, y with --dt)")
    data_rows = rows[1:] if has_header else rows
    if not data_rows:
        raise ValueError(f"{p}: only a header row, no samples")
    cols = {"t": tcol, "u": ucol, "y": ycol}
    out = {k: np.empty(len(data_rows)) for k, c in cols.items() if c is not None}
    lineno = [n for n, _ in numbered[1:]] if has_header else [n for n, _ in numbered]
    for r, row in enumerate(data_rows):
        for k, c in cols.items():
            if c is None:
                continue
            cell = row[c].strip() if c < len(row) else ""
            v = number(cell)
            if v is None or not math.isfinite(v):
                comma = re.fullmatch(r"[+-]?\d*,\d+(e[+-]?\d+)?", cell, re.IGNORECASE)
                raise ValueError(
                    f"{p}: row {lineno[r]}, column {header[c]!r}: must be a finite number, got "
                    f"{cell!r}" + (" (a decimal comma: jadrc reads numbers with a decimal point "
                                   "'.'; export the log with '.' as the decimal separator)"
                                   if comma else ""))
            out[k][r] = v
    if dt is not None:
        if "t" in out:
            idx = out["t"]
            out["t"] = (idx - idx[0]) * dt
        else:
            out["t"] = np.arange(len(data_rows)) * float(dt)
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


def write_identify(out, t, u, y, fit, result: dict, block: str | None, *, figures=True):
    """Write ``identify.json``, ``controller.toml`` (unless ``block`` is None) and
    (``figures``) ``fit.png`` (the record, every candidate model, the residual and the input)
    to ``out``; ``fit`` is the :class:`~jadrc.analysis.process_id.ProcessFit`."""
    from ..io import files

    out = Path(out)
    files.atomic_write_json(out / "identify.json", result)
    if block is not None:
        files.atomic_write_text(out / "controller.toml", block + "\n")
    if figures:
        from ..io import plotting

        files.atomic_savefig(plotting.plot_process_fit(t, u, y, fit), out / "fit.png", dpi=110)

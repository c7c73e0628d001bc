"""Tuning helpers: bandwidths from specifications, b0 from a step response, PID equivalents.

* :func:`settling_time_factor` / :func:`wc_from_settling_time`: with every closed-loop pole at
  ``-wc`` the tracking loop ``1 / (s/wc + 1)^n`` settles (stays within ``band`` of the step) at
  ``ts = tau_n(band) / wc``, ``tau_n`` the root of ``exp(-tau) sum_(k<n) tau^k / k! = band``
  (the step response of ``(s + 1)^-n`` is monotone): ``tau_1 = ln(1/band)`` = 3.91 for 2 %,
  ``tau_2`` = 5.83, ``tau_3`` = 7.52.  With controller half-gain the polynomial is
  ``s^n + k_n/2 s^(n-1) + ... + k_1/2`` and its settling time is computed from the exact step
  response.  This is the ideal (``wo -> inf``, exact ``b0``) loop; the real one settles a little
  later.
* :func:`wo_from_ratio`: ``wo = ratio * wc`` (3 to 10 is the usual range).
* :func:`identify_step`: fits ``K exp(-L s) / (T s + 1)^n`` to a measured step response
  ``(t, u, y)`` (e.g. from :func:`load_step_csv`) and returns ``b0 = K / T^n``, the high-frequency
  gain of the fitted model (``y^(n) = (K / T^n) u + ...``).
* :func:`pid_equivalent`: the continuous LADRC of order 1 or 2 is exactly a PI / PID controller in
  series with a first- / second-order low-pass: ``C(s) = (kp + ki / s + kd s) / D(s)``,
  ``D(0) = 1`` (the feedback part of ``u = F r - C y``; the error-based form has ``F = C``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._validate import check_positive_int

__all__ = ["settling_time_factor", "wc_from_settling_time", "wo_from_ratio", "identify_step",
           "StepModel", "load_step_csv", "pid_equivalent", "PIDEquivalent"]


def _check_band(band):
    band = float(band)
    if not 0 < band < 1:
        raise ValueError(f"band must be a fraction in (0, 1), e.g. 0.02 for 2 %, got {band}")
    return band


def _ptn_step(tau, n):
    """Step response of ``1 / (s + 1)^n`` at ``tau >= 0`` (0 before)."""
    tau = np.maximum(np.asarray(tau, dtype=float), 0.0)
    s = np.zeros_like(tau)
    term = np.ones_like(tau)
    for k in range(n):
        if k:
            term = term * tau / k
        s = s + term
    return 1.0 - np.exp(-tau) * s


def settling_time_factor(order, band=0.02, half_gain=False):
    """``tau`` with ``ts = tau / wc`` for the ideal closed loop of order ``order`` (see module)."""
    n = check_positive_int("order", order)
    band = _check_band(band)
    if not half_gain:
        lo, hi = 0.0, 10.0 + 10.0 * n - math.log(band)
        for _ in range(200):  # 1 - step(tau) is monotone decreasing: bisection
            mid = 0.5 * (lo + hi)
            if 1.0 - _ptn_step(mid, n) > band:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)
    from .gains import controller_gains

    k = 0.5 * np.asarray(controller_gains(n, 1.0), dtype=float)
    # companion form of s^n + k_n s^(n-1) + ... + k_1 with unit DC gain
    A = np.eye(n, k=1)
    A[-1, :] = -k
    Bv = np.zeros(n)
    Bv[-1] = k[0]
    horizon = 20.0 * n - 4.0 * math.log(band)
    steps = 40000
    h = horizon / steps
    Phi, Gam = _zoh(A, Bv, h)
    x = np.zeros(n)
    last = 0.0
    for i in range(1, steps + 1):
        x = Phi @ x + Gam
        if abs(1.0 - x[0]) > band:
            last = i * h
    return last


def _zoh(A, B, h):
    """Exact ZOH ``(exp(A h), int_0^h exp(A s) ds B)`` via the augmented exponential."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * h
    M[:n, n] = B * h
    E = _expm(M)
    return E[:n, :n], E[:n, n]


def _expm(M):
    """Matrix exponential by scaling and squaring of a Taylor series (small matrices)."""
    norm = np.abs(M).sum(axis=1).max()
    s = max(0, int(np.ceil(np.log2(max(norm, 1e-300)))) + 1)
    X = M / 2.0**s
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 30):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def wc_from_settling_time(ts, order, band=0.02, half_gain=False):
    """Controller bandwidth giving the settling time ``ts`` (seconds) to ``band`` (see module)."""
    ts = float(ts)
    if not (math.isfinite(ts) and ts > 0):
        raise ValueError(f"ts must be a positive settling time in seconds, got {ts}")
    return settling_time_factor(order, band, half_gain) / ts


def wo_from_ratio(wc, ratio=5.0):
    """``wo = ratio * wc``; ``ratio`` must be > 1 (the observer faster than the loop)."""
    wc, ratio = float(wc), float(ratio)
    if not (math.isfinite(wc) and wc > 0):
        raise ValueError(f"wc must be > 0, got {wc}")
    if not (math.isfinite(ratio) and ratio > 1):
        raise ValueError(f"ratio must be > 1 (the usual range is 3 to 10), got {ratio}")
    return ratio * wc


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
    ``y`` (any order, other columns ignored)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no such file: {p}")
    try:
        data = np.genfromtxt(p, delimiter=",", names=True, dtype=float, encoding="utf-8")
    except ValueError as e:
        raise ValueError(f"{p}: not a numeric CSV with a header row: {e}") from None
    names = {n.lower(): n for n in (data.dtype.names or ())}
    tcol = names.get("t", names.get("time"))
    missing = [c for c, v in (("t (or time)", tcol), ("u", names.get("u")),
                              ("y", names.get("y"))) if v is None]
    if missing:
        raise ValueError(f"{p}: missing column(s) {', '.join(missing)}; the header has "
                         f"{', '.join(data.dtype.names or ()) or 'no names'}")
    return (np.atleast_1d(data[tcol]), np.atleast_1d(data[names["u"]]),
            np.atleast_1d(data[names["y"]]))


@dataclass(frozen=True)
class PIDEquivalent:
    """``C(s) = (kp + ki / s + kd s) / (1 + d_1 s + ... + d_m s^m)`` (``kd = 0`` for order 1)."""

    kp: float
    ki: float
    kd: float
    filter: tuple  # (d_1, ..., d_m), highest power last

    def __call__(self, s):
        s = np.asarray(s, dtype=complex)
        den = 1.0 + sum(d * s ** (i + 1) for i, d in enumerate(self.filter))
        return (self.kp + self.ki / s + self.kd * s) / den


def pid_equivalent(ctrl):
    """The exact PI(D) + low-pass form of a continuous LADRC of order 1 or 2 (see module).

    Built from the controller's linear state space ``z' = M z + L y``, ``u = -K z``:
    ``C(s) = K (sI - M)^-1 L = [det(sI - M + L K) - det(sI - M)] / det(sI - M)``, and
    ``det(sI - M)`` has a root at 0 (the integral action of the extended state).
    """
    from .analysis import controller_polynomials

    if ctrl.dt is not None:
        raise ValueError("pid_equivalent needs a continuous controller (dt=None); the "
                         "equivalence is exact in continuous time")
    if ctrl.order not in (1, 2):
        raise ValueError(f"pid_equivalent holds for order 1 (PI) and 2 (PID), got order "
                         f"{ctrl.order}")
    num, den = (np.asarray(p, dtype=float) for p in controller_polynomials(ctrl)[0])
    # den = s * D(s) (coefficients highest power first; the constant term is zero)
    if abs(den[-1]) > 1e-9 * np.abs(den).max():
        raise ValueError("the controller has no integrator (unexpected for LADRC)")
    D = den[:-1]
    D0 = D[-1]
    N = num / D0  # = kd s^2 + kp s + ki (order 2) or kp s + ki (order 1)
    N = np.concatenate([np.zeros(3 - N.size), N]) if N.size < 3 else N[-3:]
    filt = tuple(float(c) for c in (D / D0)[::-1][1:])
    return PIDEquivalent(kp=float(N[1]), ki=float(N[2]), kd=float(N[0]), filter=filt)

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
* :mod:`jadrc.analysis.identify`: ``b0`` from a measured step response.
* :func:`pid_equivalent`: the continuous LADRC of order 1 or 2 is exactly a PI / PID controller in
  series with a first- / second-order low-pass: ``C(s) = (kp + ki / s + kd s) / D(s)``,
  ``D(0) = 1`` (the feedback part of ``u = F r - C y``; the error-based form has ``F = C``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validate import check_positive_int

__all__ = ["settling_time_factor", "wc_from_settling_time", "wo_from_ratio", "pid_equivalent",
           "PIDEquivalent"]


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
    from ..control._linear import zoh
    from ..control.gains import companion
    from .bounds import tracking_matrix

    k = 0.5 * tracking_matrix(n, 1.0)[1]  # the gains of (s + 1)^n, halved
    # companion form of s^n + k_n s^(n-1) + ... + k_1 with unit DC gain
    A = companion(k)
    Bv = np.zeros(n)
    Bv[-1] = k[0]
    horizon = 20.0 * n - 4.0 * math.log(band)
    steps = 40000
    h = horizon / steps
    Phi, Gam = zoh(A, Bv, h)
    # x_i = Phi x_(i-1) + Gam from x_0 = 0, by blocks of B samples (x_(i+B) = Phi^B x_i + x_B)
    B = 250
    X = np.zeros((B, n))
    x = np.zeros(n)
    for i in range(B):
        x = Phi @ x + Gam
        X[i] = x
    PhiB, xB = np.linalg.matrix_power(Phi, B), X[-1].copy()
    blocks = [X]
    for _ in range(-(-steps // B) - 1):
        blocks.append(blocks[-1] @ PhiB.T + xB)
    y = np.concatenate(blocks)[:steps, 0]  # samples 1 .. steps
    out = np.flatnonzero(np.abs(1.0 - y) > band)
    return float((out[-1] + 1) * h) if out.size else 0.0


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
    from .linear import controller_polynomials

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

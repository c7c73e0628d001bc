"""The dissertation's chapter 4 stability results as functions, with corrected forms.

Notation (ch. 4): the ESO error ``xt = x - xhat`` in scaled coordinates ``eps_i = xt_i / wo^(i-1)``
obeys ``eps' = wo A eps + B h / wo^n`` (4.15), ``A`` the companion matrix of ``(s + 1)^(n+1)``
(first column ``-alpha``, binomial ``alpha_i``), ``B = e_(n+1)``, ``h = df/dt``.  The tracking error
``e = [r - y, ..., r^(n-1) - y^(n-1)]`` obeys ``e' = Ae e + Axt xt`` (4.41), ``Ae`` the companion
matrix of ``(s + wc)^n``, and ``[Axt xt]_n = -(k_1 xt_1 + ... + k_n xt_n + xt_(n+1))``.

As printed:

* Theorem 1 (4.11): for ``h`` known and globally Lipschitz (constant ``c0``) the ESO error
  converges for ``wo > c = 1 + ||P B c0||^2``, ``A^T P + P A = -I``
  (:func:`theorem1_threshold`).
* Theorem 2 (4.26): for ``|h| <= delta`` and ``t >= T1``,
  ``|xt_i| <= sigma_i = xt_sum(0)/wo^(n+1) + delta nu/wo^(n-i+2) + delta mu/wo^(2n-i+3)``, with
  ``nu`` (4.19), ``mu`` (4.22) and ``T1`` (4.20) the time after which every entry of
  ``exp(wo A t)`` stays below ``wo^-(n+1)`` (:func:`sigma`, :func:`T1`).
* Theorem 4 (4.52): ``|e_i| <= rho_i`` for ``t >= T5 = max(T1, T4)`` (:func:`rho`).

What does not hold, and the corrected forms (``corrected=True``; see ``tests/test_theory.py`` and
the theory notebook for the counterexamples):

1. **(4.26), initial-error term.** ``xt_i = wo^(i-1) eps_i`` and (4.24) bounds ``|eps_i| <=
   eps_sum(0) / wo^(n+1)``, so the first term is ``eps_sum(0) / wo^(n+2-i)`` with ``eps_sum(0) =
   sum_j |xt_j(0)| / wo^(j-1)``, not ``xt_sum(0) / wo^(n+1)``: the printed form drops ``wo^(i-1)``.
   An initial error in ``yhat`` alone breaks the printed bound on the ``f`` estimate by a factor of
   about ``wo^n``. The delta terms are right: each ``[exp(A s) B]_i`` is nonnegative for the
   binomial ``alpha`` (checked), so the step ``int |g| = |int g|`` in (4.18) is valid, and the
   ``mu`` term can be dropped: ``|p_i| <= delta |(A^-1 B)_i| / wo^(n+1)`` directly. Corrected:
   ``sigma_i = (eps_sum(0) + delta nu_i) / wo^(n+2-i)``, ``nu_i = |(A^-1 B)_i|``.
2. **(4.44), the same step for the tracking error, is not valid**: ``[exp(Ae s)]_(i,n)`` changes
   sign for ``i >= 2`` (e.g. ``(1 - wc s) exp(-wc s)`` for n = 2), so ``|int g| < int |g|``; and
   the convolution over ``[0, T1]``, where the ESO error peaks, is bounded with ``sigma`` although
   ``sigma`` holds only after ``T1``. A bounded ``h`` that switches sign drives ``e_2`` above the
   printed ``rho_2``. Corrected (valid for every ``t >= T1``): ``|e_i(t)| <= |[exp(Ae t) e(0)]_i| +
   G_peak int_(t-T1)^t |[exp(Ae s)]_(i,n)| ds + gamma l_i``, with ``gamma = sum_j k_j sigma_j +
   sigma_(n+1)`` (the corrected sigmas), ``l_i = int_0^inf |[exp(Ae s)]_(i,n)| ds`` and ``G_peak``
   a bound of ``|[Axt xt]_n|`` during ``[0, T1]``; as ``t -> inf`` it tends to ``gamma l_i`` (``l_1
   = 1/wc^n``, ``l_2 = 2/(e wc)`` for n = 2).

All matrix exponentials are exact: ``A + I`` and ``Ae + wc I`` are nilpotent, so
``exp(A s) = exp(-s) sum_(k<=n) (A + I)^k s^k / k!``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._validate import check_positive_int
from ..control.gains import companion

__all__ = ["eso_matrices", "nu_mu", "theorem1_threshold", "T1", "T4", "sigma", "rho",
           "check_eso", "check_tracking", "BoundCheck", "expm_companion"]


def _alpha(n):
    return np.array([math.comb(n + 1, i) for i in range(1, n + 2)], dtype=float)


def eso_matrices(order):
    """``(A, B)`` of (4.7): the companion matrix of ``(s + 1)^(n+1)`` and ``e_(n+1)``."""
    n = check_positive_int("order", order)
    N = n + 1
    A = np.zeros((N, N))
    A[:, 0] = -_alpha(n)
    A[:-1, 1:] = np.eye(n)
    B = np.zeros(N)
    B[-1] = 1.0
    return A, B


def tracking_matrix(order, wc):
    """``Ae`` of (4.41): companion (controllable form) matrix of ``(s + wc)^n``."""
    n = check_positive_int("order", order)
    k = np.array([math.comb(n, i - 1) * wc ** (n + 1 - i) for i in range(1, n + 1)])
    return companion(k), k


def expm_companion(M, pole, s):
    """``exp(M s)`` for a matrix whose eigenvalues all equal ``pole`` (exact: ``M - pole I`` is
    nilpotent), for an array of times ``s`` -> shape ``s.shape + M.shape``."""
    s = np.asarray(s, dtype=float)
    N = M.shape[0]
    Nil = M - pole * np.eye(N)
    out = np.zeros(s.shape + (N, N))
    P = np.eye(N)
    for k in range(N):
        out = out + (s[..., None, None] ** k / math.factorial(k)) * P
        P = P @ Nil
    return np.exp(pole * s)[..., None, None] * out


def nu_mu(order):
    """``(nu, mu)`` of (4.19) and (4.22): ``nu = max(1/a_(n+1), a_(i-1)/a_(n+1))`` and
    ``mu = max(1/a_(n+1), 1 + a_(i-1)/a_(n+1))`` over ``i = 2..n+1``."""
    a = _alpha(check_positive_int("order", order))
    an = a[-1]
    nu = max(1 / an, max(a[:-1] / an))
    mu = max(1 / an, max(1 + a[:-1] / an))
    return float(nu), float(mu)


def _lyap(A):
    """``P`` with ``A^T P + P A = -I`` (vectorized solve)."""
    N = A.shape[0]
    K = np.kron(np.eye(N), A.T) + np.kron(A.T, np.eye(N))
    return np.linalg.solve(K, -np.eye(N).reshape(-1)).reshape(N, N)


def theorem1_threshold(order, c0):
    """Theorem 1: the ESO with a known, globally Lipschitz ``h`` (constant ``c0``) converges for
    ``wo > c = 1 + ||P B c0||^2`` (and ``wo >= 1``, used in (4.11))."""
    A, B = eso_matrices(order)
    P = _lyap(A)
    return max(1.0, 1.0 + float(np.linalg.norm(P @ B * c0)) ** 2)


def _last_exceed(M, pole, thresh, scale):
    """Last time ``t`` at which ``max_ij |exp(M t)_ij| > thresh`` (exact entries; the envelope
    decays like ``t^(N-1) exp(pole t)`` so the grid ends where it is far below)."""
    N = M.shape[0]
    hi = 1.0
    while True:  # grow until the entries (bounded by a decaying envelope) are far below
        env = math.exp(pole * hi) * sum(np.abs(np.linalg.matrix_power(M - pole * np.eye(N), k))
                                        .max() * hi**k / math.factorial(k) for k in range(N))
        if env < 1e-3 * thresh and hi > 5 / scale:
            break
        hi *= 1.5
    ts = np.linspace(0.0, hi, 200001)
    big = np.abs(expm_companion(M, pole, ts)).reshape(ts.size, -1).max(axis=1) > thresh
    if not big.any():
        return 0.0
    i = int(np.flatnonzero(big)[-1])
    if i + 1 >= ts.size:
        return float(ts[-1])
    a, b = ts[i], ts[i + 1]
    for _ in range(60):
        m = 0.5 * (a + b)
        if np.abs(expm_companion(M, pole, np.array([m]))[0]).max() > thresh:
            a = m
        else:
            b = m
    return float(b)


def T1(order, wo):
    """(4.20): the time after which every entry of ``exp(wo A t)`` stays below ``wo^-(n+1)``."""
    A, _ = eso_matrices(order)
    n = order
    return _last_exceed(A * wo, -wo, wo ** -(n + 1), wo)


def T4(order, wc):
    """(4.46): the time after which every entry of ``exp(Ae t)`` stays below ``wc^-(n+1)``."""
    Ae, _ = tracking_matrix(order, wc)
    return _last_exceed(Ae, -wc, wc ** -(order + 1), wc)


def sigma(order, wo, delta, xtilde0=None, *, corrected=False):
    """Bounds ``sigma_i`` (``i = 1..n+1``) on ``|xt_i(t)|`` for ``t >= T1`` (4.26) as printed, or
    the corrected form (module docstring).  ``xtilde0``: the initial ESO error (default 0)."""
    n = check_positive_int("order", order)
    N = n + 1
    x0 = np.zeros(N) if xtilde0 is None else np.abs(np.asarray(xtilde0, dtype=float))
    if x0.shape != (N,):
        raise ValueError(f"xtilde0 must have {N} values, got shape {x0.shape}")
    i = np.arange(1, N + 1)
    if not corrected:
        nu, mu = nu_mu(n)
        return (x0.sum() / wo ** (n + 1) + delta * nu / wo ** (n - i + 2)
                + delta * mu / wo ** (2 * n - i + 3))
    A, B = eso_matrices(n)
    nu_i = np.abs(np.linalg.solve(A, B))
    eps_sum = float(np.sum(x0 / wo ** (i - 1)))
    return (eps_sum + delta * nu_i) / wo ** (n + 2 - i)


def _tracking_pieces(order, wc, wo, delta, xtilde0):
    """The t-independent parts of the corrected tracking bound."""
    n = order
    Ae, k = tracking_matrix(n, wc)
    sig = sigma(n, wo, delta, xtilde0, corrected=True)
    gamma = float(k @ sig[:n] + sig[n])
    horizon = 40.0 * n / wc
    s = np.linspace(0.0, horizon, 400001)
    g = np.abs(expm_companion(Ae, -wc, s)[:, :, n - 1])
    cum = np.concatenate([np.zeros((1, n)), np.cumsum(0.5 * (g[1:] + g[:-1]) * (s[1] - s[0]),
                                                      axis=0)])
    # peaking during [0, T1]: |xt_j| <= wo^(j-1) (max_s sum_k |[exp(A s)]_jk| eps_k(0)
    # + delta nu_j / wo^(n+1))
    A, B = eso_matrices(n)
    N = n + 1
    x0 = np.zeros(N) if xtilde0 is None else np.abs(np.asarray(xtilde0, dtype=float))
    j = np.arange(1, N + 1)
    ss = np.linspace(0.0, 40.0 * N, 20001)
    Es = np.abs(expm_companion(A, -1.0, ss))
    peak_eps = (Es @ (x0 / wo ** (j - 1))).max(axis=0) + delta * np.abs(
        np.linalg.solve(A, B)) / wo ** (n + 1)
    peak_x = wo ** (j - 1) * peak_eps
    g_peak = float(k @ peak_x[:n] + peak_x[n])
    return dict(Ae=Ae, gamma=gamma, l_inf=cum[-1], g_peak=g_peak, s=s, cum=cum,
                t1=T1(n, wo))


def _corrected_rho_at(p, e0, t):
    """The corrected bound at the times ``t`` (array) -> (len(t), n)."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    s, cum = p["s"], p["cum"]

    def integral(x):
        x = np.clip(x, 0.0, s[-1])
        return np.stack([np.interp(x, s, cum[:, i]) for i in range(cum.shape[1])], axis=-1)

    wc = -np.linalg.eigvals(p["Ae"]).real.mean()
    first = np.abs(expm_companion(p["Ae"], -wc, t) @ e0)
    mid = integral(t) - integral(t - p["t1"])
    return first + p["g_peak"] * mid + p["gamma"] * p["l_inf"]


def rho(order, wc, wo, delta, xtilde0=None, e0=None, *, corrected=False, t=None):
    """Bounds ``rho_i`` (``i = 1..n``) on the tracking errors ``|e_i(t)|``.

    Printed (4.52), valid (as claimed) for ``t >= T5 = max(T1, T4)``; ``sigma`` there is
    ``max_i sigma_i`` of (4.26).  ``corrected=True``: the bound of the module docstring at time
    ``t >= T1`` (default: ``t -> inf``, the ultimate bound ``gamma l_i``).
    """
    n = check_positive_int("order", order)
    e0 = np.zeros(n) if e0 is None else np.asarray(e0, dtype=float)
    if e0.shape != (n,):
        raise ValueError(f"e0 must have {n} values, got shape {e0.shape}")
    if not corrected:
        _, k = tracking_matrix(n, wc)
        s = float(np.max(sigma(n, wo, delta, xtilde0)))
        ksum = 1.0 + k.sum()
        esum = np.abs(e0).sum()
        first = (esum / wc ** (n + 1) + ksum * s / wc**n
                 + (1 + k[1:].sum()) * ksum * s / wc ** (2 * n + 1))
        rest = (esum + ksum * s) / wc ** (n + 1)
        return np.array([first] + [rest] * (n - 1))
    p = _tracking_pieces(n, wc, wo, delta, xtilde0)
    if t is None:
        return p["gamma"] * p["l_inf"]
    if float(t) < p["t1"]:
        raise ValueError(f"the corrected bound holds for t >= T1 = {p['t1']:.4g} s, got t = {t}")
    return _corrected_rho_at(p, e0, t)[0]


@dataclass(frozen=True)
class BoundCheck:
    """Observed maxima after ``t_from`` against a bound, per component."""

    t_from: float
    bound: np.ndarray
    observed: np.ndarray
    ratio: np.ndarray  # bound / observed (conservativeness; < 1 means violated)
    holds: bool


def _check(t, err, bound, t_from):
    t = np.asarray(t, dtype=float)
    err = np.abs(np.asarray(err, dtype=float))
    after = t >= t_from
    if not after.any():
        raise ValueError(f"the trajectory ends before t = {t_from:.4g} s, where the bound "
                         f"starts to hold; simulate longer")
    obs = err[after].max(axis=0)
    with np.errstate(divide="ignore"):
        ratio = np.where(obs > 0, bound / np.maximum(obs, 1e-300), np.inf)
    return BoundCheck(t_from=float(t_from), bound=np.asarray(bound), observed=obs, ratio=ratio,
                      holds=bool(np.all(obs <= bound * (1 + 1e-9))))


def check_eso(t, xtilde, order, wo, delta, xtilde0=None, *, corrected=True):
    """Check an ESO error trajectory ``xtilde`` (T, n+1) (e.g. ``res.ext - res.xhat`` from
    :func:`jadrc.simulate` with a continuous or finely sampled ESO) against ``sigma`` after
    ``T1``.  ``delta`` bounds ``|h| = |df/dt|`` over the run (known, or measured)."""
    bound = sigma(order, wo, delta, xtilde0, corrected=corrected)
    return _check(t, xtilde, bound, T1(order, wo))


def check_tracking(t, e, order, wc, wo, delta, xtilde0=None, e0=None, *, corrected=True):
    """Check a tracking-error trajectory ``e`` (T, n) (``[r - y, r' - y', ...]``) against
    ``rho``: printed after ``T5 = max(T1, T4)``; corrected: pointwise at every sample after
    ``T1`` (``bound`` reports the ultimate bound, ``ratio`` the smallest bound / error)."""
    if not corrected:
        bound = rho(order, wc, wo, delta, xtilde0, e0)
        return _check(t, e, bound, max(T1(order, wo), T4(order, wc)))
    n = check_positive_int("order", order)
    e0 = np.zeros(n) if e0 is None else np.asarray(e0, dtype=float)
    t = np.asarray(t, dtype=float)
    e = np.abs(np.asarray(e, dtype=float)).reshape(t.size, n)
    p = _tracking_pieces(n, wc, wo, delta, xtilde0)
    after = t >= p["t1"]
    if not after.any():
        raise ValueError(f"the trajectory ends before T1 = {p['t1']:.4g} s; simulate longer")
    b = _corrected_rho_at(p, e0, t[after])
    ratio = (b / np.maximum(e[after], 1e-300)).min(axis=0)
    return BoundCheck(t_from=p["t1"], bound=p["gamma"] * p["l_inf"], observed=e[after].max(0),
                      ratio=ratio, holds=bool(np.all(e[after] <= b * (1 + 1e-9))))

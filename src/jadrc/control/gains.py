"""Bandwidth parameterization of linear ADRC gains, continuous and discrete.

Notation (dissertation, ch. 4): a plant of order ``n`` is written as the extended model

    x' = A x + B b0 u + E h,   y = C x,    x = [y, y', ..., y^(n-1), f]

with ``A`` the ``(n+1) x (n+1)`` shift (companion) matrix (4.7), ``B = e_n``, ``E = e_{n+1}`` and
``C = e_1``.  All gains here are plain functions of ``(order, bandwidth[, dt])`` and are
differentiable in the bandwidth.
"""

from __future__ import annotations

import math
from fractions import Fraction
from functools import cache

import jax.numpy as jnp
import numpy as np

from .._validate import check_dt, check_positive_int

__all__ = [
    "observer_gains",
    "controller_gains",
    "discrete_observer_gains",
    "extended_model",
    "zoh_extended_model",
]


def observer_gains(order: int, wo):
    """Continuous ESO gains ``l_i = C(n+1, i) wo^i``, ``i = 1..n+1`` (eqs. 4.4-4.5).

    The characteristic polynomial ``s^(n+1) + l_1 s^n + ... + l_(n+1)`` equals ``(s + wo)^(n+1)``:
    all observer poles at ``-wo``.  Returns an array of shape ``wo.shape + (n+1,)``.
    """
    n = check_positive_int("order", order)
    wo = jnp.asarray(wo)
    coeffs = jnp.asarray([math.comb(n + 1, i) for i in range(1, n + 2)], dtype=wo.dtype
                         if jnp.issubdtype(wo.dtype, jnp.floating) else None)
    powers = jnp.arange(1, n + 2)
    return coeffs * wo[..., None] ** powers


def controller_gains(order: int, wc):
    """Controller gains ``k_i = C(n, i-1) wc^(n+1-i)``, ``i = 1..n`` (eq. 4.27).

    They make ``s^n + k_n s^(n-1) + ... + k_1 = (s + wc)^n``: all closed-loop poles at ``-wc``
    (for n = 2: ``k_1 = wc^2``, ``k_2 = 2 wc``, eq. 3.11).  Returns shape ``wc.shape + (n,)``.
    """
    n = check_positive_int("order", order)
    wc = jnp.asarray(wc)
    coeffs = jnp.asarray([math.comb(n, i - 1) for i in range(1, n + 1)], dtype=wc.dtype
                         if jnp.issubdtype(wc.dtype, jnp.floating) else None)
    powers = jnp.arange(n, 0, -1)
    return coeffs * wc[..., None] ** powers


def extended_model(order: int):
    """``(A, B, C, E)`` of the continuous extended model, as numpy float arrays (b0 = 1)."""
    n = check_positive_int("order", order)
    N = n + 1
    A = np.eye(N, k=1)
    B = np.zeros(N)
    B[n - 1] = 1.0
    C = np.zeros(N)
    C[0] = 1.0
    E = np.zeros(N)
    E[n] = 1.0
    return A, B, C, E


def zoh_extended_model(order: int, dt: float):
    """Exact zero-order-hold discretization of the extended model (b0 = 1).

    ``Ad = exp(A dt)`` has entries ``dt^(j-i)/(j-i)!``; ``Bd = int_0^dt exp(A s) ds B`` has
    ``Bd_i = dt^(n-i+1)/(n-i+1)!`` (``i <= n``, zero for the extended state); ``Ed`` likewise for
    an input entering the extended state.  Returns numpy arrays ``(Ad, Bd, Ed)``.
    """
    n = check_positive_int("order", order)
    N = n + 1
    Ad = np.zeros((N, N))
    for i in range(N):
        for j in range(i, N):
            Ad[i, j] = dt ** (j - i) / math.factorial(j - i)
    Bd = np.array([dt ** (n - i) / math.factorial(n - i) if i < n else 0.0 for i in range(N)])
    Ed = np.array([dt ** (N - i) / math.factorial(N - i) for i in range(N)])
    return Ad, Bd, Ed


@cache
def _current_observer_basis(order: int):
    """Exact rational vectors ``v_k`` with ``L_s = sum_k C(N,k) (1-beta)^(N-k) v_k``.

    Derivation: in the scaled coordinates ``x_s = diag(dt^i) x`` the ZOH transition matrix is the
    constant matrix ``M_ij = 1/(j-i)!`` and ``C_s = e_1``.  The current (predictor-corrector)
    observer has error dynamics ``(I - L C) Ad``, i.e. the observer pair is ``(M, e_1^T M)``.
    Ackermann's formula gives ``L_s = phi(M) O^-1 e_N`` with ``O`` the rows ``e_1^T M^k``,
    ``k = 1..N`` and ``phi(z) = (z - beta)^N``.  Because ``M - I`` is nilpotent,
    ``phi(M) = sum_{k<N} C(N,k) (1-beta)^(N-k) (M-I)^k``: the gains are polynomials in
    ``1 - beta`` with constant coefficients, computed here in exact arithmetic.
    """
    N = order + 1
    M = [[Fraction(1, math.factorial(j - i)) if j >= i else Fraction(0) for j in range(N)]
         for i in range(N)]

    def matmul(X, Y):
        return [[sum(X[i][k] * Y[k][j] for k in range(N)) for j in range(N)] for i in range(N)]

    rows = []
    P = M
    for _ in range(N):
        rows.append(list(P[0]))
        P = matmul(P, M)
    # Solve O z = e_N exactly (Gauss-Jordan over the rationals).
    aug = [rows[i] + [Fraction(1 if i == N - 1 else 0)] for i in range(N)]
    for c in range(N):
        p = next(r for r in range(c, N) if aug[r][c] != 0)
        aug[c], aug[p] = aug[p], aug[c]
        piv = aug[c][c]
        aug[c] = [v / piv for v in aug[c]]
        for r in range(N):
            if r != c and aug[r][c] != 0:
                fac = aug[r][c]
                aug[r] = [a - fac * b for a, b in zip(aug[r], aug[c])]
    z = [aug[i][N] for i in range(N)]
    MI = [[M[i][j] - (1 if i == j else 0) for j in range(N)] for i in range(N)]
    basis = []
    v = z
    for _ in range(N):
        basis.append([float(c) for c in v])
        v = [sum(MI[i][k] * v[k] for k in range(N)) for i in range(N)]
    return np.asarray(basis)  # (N, N): row k is v_k


def discrete_observer_gains(order: int, wo, dt: float):
    """Gains of the discrete current (predictor-corrector) ESO, ZOH model.

    Following Miklosovic, Radke & Gao (ACC 2006): predictor ``xbar_k = Ad xhat_{k-1} + Bd u_{k-1}``,
    corrector ``xhat_k = xbar_k + L (y_k - C xbar_k)``.  The error dynamics matrix
    ``(I - L C) Ad`` has all ``n+1`` eigenvalues at ``beta = exp(-wo dt)``.  For n = 1 this gives
    ``L = [1 - beta^2, (1-beta)^2/dt]``, for n = 2
    ``L = [1 - beta^3, 3/(2 dt) (1-beta)^2 (1+beta), (1-beta)^3/dt^2]`` as in the paper; any order
    is supported.  Returns shape ``wo.shape + (n+1,)``.
    """
    n = check_positive_int("order", order)
    dt = check_dt("dt", dt, allow_none=False)
    N = n + 1
    basis = _current_observer_basis(n)
    wo = jnp.asarray(wo)
    one_minus_beta = -jnp.expm1(-wo * dt)  # accurate for small wo*dt
    ls = 0.0
    for k in range(N):
        ls = ls + math.comb(N, k) * one_minus_beta[..., None] ** (N - k) * jnp.asarray(
            basis[k], dtype=one_minus_beta.dtype)
    scale = jnp.asarray([dt ** -i for i in range(N)], dtype=one_minus_beta.dtype)
    return ls * scale


def companion(k):
    """The companion (controllable form) matrix of ``s^n + k_n s^(n-1) + ... + k_1``: ones on
    the superdiagonal, ``-k`` in the last row (numpy float64)."""
    k = np.asarray(k, dtype=float)
    A = np.eye(k.shape[0], k=1)
    A[-1, :] = -k
    return A

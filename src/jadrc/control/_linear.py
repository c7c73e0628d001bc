"""Linear-system pieces shared by the transfer-function form and the linear analysis.

The (linear) LADRC is a linear system from ``(y, u_applied, reference)`` to the unclipped control
law ``v``.  With the ESO estimate ``z`` it reads, per sample (discrete) or in continuous time:

* zoh (current observer):  ``z_k = Phi z_(k-1) + Gam u_(k-1) + L y_k``,
  ``Phi = (I - L C) Ad``, ``Gam = (I - L C) Bd b0``;
* euler:                   ``z_k = Phi z_(k-1) + Gam u_(k-1) + dt L y_(k-1)``,
  ``Phi = I + dt (A - L C)``, ``Gam = dt B b0``;
* continuous:              ``z' = (A - L C) z + B b0 u + L y``;

and ``v = -K z + (k . rho[:n] + rho[n]) / b0`` with ``K = [k_1, ..., k_n, 1] / b0`` and ``rho`` the
reference vector ``[r, r', ..., r^(n)]``.  Everything here is plain ``jax.numpy`` (differentiable in
the bandwidths and b0).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import gains as _gains


def charpoly(M):
    """Coefficients ``[1, c_1, ..., c_N]`` of ``det(z I - M)`` (Faddeev-LeVerrier; exact for the
    small matrices here and differentiable); numpy in, numpy out."""
    xp = np if isinstance(M, np.ndarray) else jnp
    N = M.shape[0]
    eye = xp.eye(N, dtype=M.dtype)
    B = eye
    coeffs = [xp.ones((), M.dtype)]
    for k in range(1, N + 1):
        AB = M @ B
        ck = -xp.trace(AB) / k
        coeffs.append(ck)
        B = AB + ck * eye
    return xp.stack(coeffs)


def law_gains(ctrl, dtype):
    """``K = [k_1, ..., k_n, 1] / b0``: ``v = -K z + K . rho`` (the reference weights equal the
    feedback weights: ``k_i`` on ``r^(i-1)`` and 1 on the feedforward ``r^(n)``)."""
    k = ctrl.controller_gains().astype(dtype)
    b0 = jnp.asarray(ctrl.b0, dtype)
    return jnp.concatenate([k, jnp.ones((1,), dtype)]) / b0


def discrete_matrices(ctrl, dtype):
    """``(Phi, Gam, Ly0, Ly1)`` of the discrete linear ESO of ``ctrl`` (see the module doc)."""
    n = ctrl.order
    N = n + 1
    eso = ctrl.eso
    A, B, C, _ = (jnp.asarray(a, dtype) for a in _gains.extended_model(n))
    L = eso.gains().astype(dtype)
    b0 = jnp.asarray(ctrl.b0, dtype)
    eye = jnp.eye(N, dtype=dtype)
    if ctrl.discretization == "zoh":
        Ad, Bd, _ = (jnp.asarray(a, dtype) for a in _gains.zoh_extended_model(n, ctrl.dt))
        IL = eye - jnp.outer(L, C)
        return IL @ Ad, IL @ Bd * b0, L, jnp.zeros_like(L)
    return eye + ctrl.dt * (A - jnp.outer(L, C)), ctrl.dt * B * b0, jnp.zeros_like(L), ctrl.dt * L


def difference_equation(ctrl, dtype):
    """Coefficients of ``w_k = -K z_k`` as a difference equation in the delay ``q = z^-1``:

        sum_j a_j w_(k-j) = sum_j ny_j y_(k-j) + sum_j nu_j u_(k-j),   a_0 = 1,

    each of length ``N = n + 2`` (``j = 0..n+1``; ``nu_0 = 0``).  ``a`` is the characteristic
    polynomial of ``Phi`` (for the bandwidth parameterization ``(1 - beta q)^(n+1)``); the
    numerators are ``a(q) H(q)`` truncated, with ``H`` the Markov parameters ``-K Phi^j (.)``.
    """
    Phi, Gam, Ly0, Ly1 = discrete_matrices(ctrl, dtype)
    K = law_gains(ctrl, dtype)
    N = Phi.shape[0]
    a = charpoly(Phi)  # [1, c_1, ..., c_N] = coefficients of det(I - q Phi) in q
    hy, hu = [], []
    P = jnp.eye(N, dtype=dtype)  # Phi^j
    prev = None  # Phi^(j-1)
    for _ in range(N + 1):
        hy_j = -K @ (P @ Ly0)
        hu_j = jnp.zeros((), dtype)
        if prev is not None:
            hy_j = hy_j - K @ (prev @ Ly1)
            hu_j = -K @ (prev @ Gam)
        hy.append(hy_j)
        hu.append(hu_j)
        prev, P = P, Phi @ P
    hy = jnp.stack(hy)
    hu = jnp.stack(hu)
    ny = jnp.stack([sum(a[i] * hy[j - i] for i in range(j + 1)) for j in range(N + 1)])
    nu = jnp.stack([sum(a[i] * hu[j - i] for i in range(j + 1)) for j in range(N + 1)])
    return a, ny, nu


def zoh(A, B, dt):
    """Exact zero-order-hold discretization ``(exp(A dt), int_0^dt exp(A s) ds B)`` by the
    augmented matrix exponential of ``[[A, B], [0, 0]] dt``.  ``B`` is (n,) or (n, p) and
    ``Bd`` has its shape.  numpy inputs give numpy float64 (scipy); anything else is computed
    by ``jax.scipy.linalg.expm`` (differentiable, traceable)."""
    host = isinstance(A, np.ndarray) and isinstance(B, np.ndarray)
    xp = np if host else jnp
    A = xp.asarray(A)
    B = xp.asarray(B)
    n = A.shape[0]
    B2 = B.reshape((n, -1))
    p = B2.shape[1]
    M = xp.zeros((n + p, n + p), A.dtype)
    if host:
        M[:n, :n] = A * dt
        M[:n, n:] = B2 * dt
        from scipy.linalg import expm

        E = expm(M)
    else:
        M = M.at[:n, :n].set(A * dt).at[:n, n:].set(B2 * dt)
        E = jax.scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:].reshape(B.shape)


def prefilter_polynomials(ctrl, dtype):
    """``(num, den)`` in powers of ``z`` (highest first, degree ``n``) of ``K . rho(z) / r(z)``:
    the law's reference term through the 2-DOF prefilter of ``ctrl`` (``r_tau``, see
    :class:`jadrc.LADRC`).  Stage ``m`` of the cascade is ``((1 - a) z / (z - a))^m r``, so over
    the common denominator ``(z - a)^n`` it is ``(1 - a)^m z^m (z - a)^(n - m)``."""
    import math

    n = ctrl.order
    K = law_gains(ctrl, dtype)
    T = jnp.asarray(ctrl.r_tau, dtype)
    a = jnp.exp(-ctrl.dt / T)
    one = jnp.ones((1,), dtype)
    lag = jnp.stack([jnp.ones((), dtype), -a])  # z - a

    def power(p, k):
        out = one
        for _ in range(k):
            out = jnp.convolve(out, p)
        return out

    def stage(m):  # (1 - a)^m z^m (z - a)^(n - m), n + 1 coefficients
        return (1 - a) ** m * jnp.concatenate([power(lag, n - m), jnp.zeros((m,), dtype)])

    num = jnp.zeros((n + 1,), dtype)
    for i in range(n + 1):
        rho_i = sum((-1) ** j * math.comb(i, j) * stage(n - i + j) for j in range(i + 1)) / T**i
        num = num + K[i] * rho_i
    return num, power(lag, n)

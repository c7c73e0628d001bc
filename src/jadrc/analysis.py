"""Linear analysis of LADRC loops.

:func:`noise_to_control_variance`: the steady-state variance of the control signal per unit
variance of white measurement noise, for the discrete LADRC (ZOH current observer) in closed
loop with its own design model ``b0 / s^n`` (ZOH-sampled), from a discrete Lyapunov equation.
This is the squared H2 norm of the noise-to-control transfer ``-C/(1 + P C)`` and is
differentiable in ``wc``, ``wo`` and ``b0``.

:func:`controller_polynomials`: the linear LADRC as the two-degree-of-freedom controller
``u = F r - C y`` (scalar reference without derivatives, no limits), as numerator / denominator
coefficients in ``s`` (continuous) or ``z`` (discrete).
"""

from __future__ import annotations

import jax.numpy as jnp

from . import _linear
from . import gains as _gains

__all__ = ["noise_to_control_variance", "discrete_lyapunov", "controller_polynomials"]


def discrete_lyapunov(F, Q):
    """Solve ``P = F P F^T + Q`` (F stable) by vectorization; differentiable."""
    n = F.shape[0]
    lhs = jnp.eye(n * n, dtype=F.dtype) - jnp.kron(F, F)
    return jnp.linalg.solve(lhs, Q.reshape(-1)).reshape(n, n)


def noise_to_control_variance(ctrl):
    """``Var(u) / Var(v)`` in steady state for white measurement noise ``v``.

    Loop: plant ``x_(k+1) = Ap x_k + Bp u_k`` (exact ZOH of ``b0 / s^n``), measurement
    ``y_k = x_k,1 + v_k``, ESO ``z_k = (I - L C)(Ad z_(k-1) + Bd b0 u_(k-1)) + L y_k``, control
    ``u_k = -(sum_i k_i z_k,i + z_k,n+1) / b0`` (zero reference; no limits).  With the augmented
    state ``q_k = [x_k, z_(k-1)]``: ``q_(k+1) = F q_k + G v_k``, ``u_k = H q_k + D v_k`` and
    ``Var(u) = H P H^T + D^2`` with ``P = F P F^T + G G^T``.
    """
    if ctrl.dt is None or ctrl.discretization != "zoh":
        raise ValueError("noise_to_control_variance needs a discrete controller with "
                         "discretization='zoh'")
    n = ctrl.order
    N = n + 1
    dtype = jnp.result_type(float, ctrl.wo)
    Ad, Bd, _ = (jnp.asarray(a, dtype) for a in _gains.zoh_extended_model(n, ctrl.dt))
    L = _gains.discrete_observer_gains(n, ctrl.wo, ctrl.dt).astype(dtype)
    K = jnp.concatenate([_gains.controller_gains(n, ctrl.wc).astype(dtype), jnp.ones(1, dtype)])
    b0 = jnp.asarray(ctrl.b0, dtype)
    e1 = jnp.zeros(N, dtype).at[0].set(1.0)
    M = (jnp.eye(N, dtype=dtype) - jnp.outer(L, e1)) @ (Ad - jnp.outer(Bd, K))
    Ap = Ad[:n, :n]
    Bp = b0 * Bd[:n]
    e1n = jnp.zeros(n, dtype).at[0].set(1.0)
    kl = K @ L / b0  # u_k = -kl (x_k,1 + v_k) - (K M / b0) z_(k-1)
    km = K @ M / b0
    F = jnp.block([[Ap - kl * jnp.outer(Bp, e1n), -jnp.outer(Bp, km)],
                   [jnp.outer(L, e1n), M]])
    G = jnp.concatenate([-kl * Bp, L])
    H = jnp.concatenate([-kl * e1n, -km])
    P = discrete_lyapunov(F, jnp.outer(G, G))
    return H @ P @ H + kl**2


def controller_polynomials(ctrl):
    """``((num_C, den), (num_F, den))``, coefficients highest power first, of the linear
    controller ``u = F r - C y`` (scalar reference without derivatives, limits inactive).

    Continuous: with ``M = A - L C - B [k, 1]`` (the ESO closed through the law),
    ``C(s) = K (sI - M)^-1 L = [det(sI - M + L K) - det(sI - M)] / det(sI - M)`` and
    ``F(s) = (k_1 / b0) det(sI - A + L C) / det(sI - M)`` (matrix determinant lemma).
    Discrete (zoh or euler, any form): from the difference equation
    ``a(q) w = n_y(q) y + n_u(q) u`` of :func:`jadrc._linear.difference_equation`,
    ``C = -n_y / (a - n_u)`` and ``F = (k_1 / b0) a / (a - n_u)``, in powers of ``z``.
    The error-based form is one-degree-of-freedom: ``F = C``.  Nonlinear options (fal, TD) have
    no transfer function and raise.
    """
    if getattr(ctrl, "eso_fal_delta", None) is not None or \
            getattr(ctrl, "sef_fal_delta", None) is not None:
        raise ValueError("controller_polynomials needs a linear controller (no fal options)")
    if getattr(ctrl, "td_speed", None) is not None:
        raise ValueError("controller_polynomials: the tracking differentiator is nonlinear; "
                         "build the controller without td_speed")
    if ctrl.model is not None:
        raise ValueError("controller_polynomials needs model=None")
    dtype = jnp.result_type(float, ctrl.wo)
    n = ctrl.order
    K, _ = _linear.law_gains(ctrl, dtype)
    b0 = jnp.asarray(ctrl.b0, dtype)
    k1 = ctrl.controller_gains().astype(dtype)[0]
    if ctrl.dt is None:
        A, B, C, _ = (jnp.asarray(a, dtype) for a in _gains.extended_model(n))
        L = ctrl.eso.continuous_gains().astype(dtype)
        ALC = A - jnp.outer(L, C)
        M = ALC - b0 * jnp.outer(B, K)
        den = _linear.charpoly(M)
        num_c = _linear.charpoly(M - jnp.outer(L, K)) - den
        num_f = (k1 / b0) * _linear.charpoly(ALC)
    else:
        a, ny, nu = _linear.difference_equation(ctrl, dtype)
        den = a - nu
        num_c = -ny
        num_f = (k1 / b0) * a
    if ctrl.form == "error":
        num_f = num_c
    return (num_c, den), (num_f, den)

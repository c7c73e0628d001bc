"""Linear analysis of LADRC loops.

:func:`noise_to_control_variance`: the steady-state variance of the control signal per unit
variance of white measurement noise, for the discrete LADRC (ZOH current observer) in closed
loop with its own design model ``b0 / s^n`` (ZOH-sampled), from a discrete Lyapunov equation.
This is the squared H2 norm of the noise-to-control transfer ``-C/(1 + P C)`` and is
differentiable in ``wc``, ``wo`` and ``b0``.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import gains as _gains

__all__ = ["noise_to_control_variance", "discrete_lyapunov"]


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

"""Dynamic matrix control (DMC): the linear MPC baseline of the distillation study (6.1).

From the plant's unit-step responses ``S_k`` (``k = 1..N``, ``m x p`` each, sampled every
``Ts``), the outputs over the prediction horizon ``P`` respond to the next ``M`` moves through the
dynamic matrix ``A`` (``(P m) x (M p)``, block ``(i, j) = S_(i-j+1)`` for ``i >= j``).  Each
sample minimizes

    J = || Wy (r - yfree - A du) ||^2 + || Wu du ||^2

over the moves ``du`` (MATLAB MPC convention: the weights multiply inside the squares), with the
free response ``yfree`` corrected by the output-bias disturbance estimate ``y_meas - yhat`` (the
usual DMC feedback).  Unconstrained, ``du = (A^T Q A + R)^-1 A^T Q e`` in closed form; only the
first move is applied (receding horizon).  Optional input bounds clip the applied input.

The controller follows the :func:`jadrc.simulate` protocol (discrete, sample time ``Ts``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import check_dt

__all__ = ["DMC", "dmc_gain"]


def dynamic_matrix(S, P, M):
    """``A`` from step responses ``S`` (N, m, p) (``S[k]`` at time ``(k+1) Ts``)."""
    N, m, p = S.shape
    if P > N or M > P:
        raise ValueError(f"need control horizon <= prediction horizon <= model horizon, got "
                         f"M={M}, P={P}, N={N}")
    A = np.zeros((P * m, M * p))
    for i in range(P):
        for j in range(min(i + 1, M)):
            A[i * m:(i + 1) * m, j * p:(j + 1) * p] = S[i - j]
    return A


def dmc_gain(S, P, M, wy, wu):
    """First-move gain ``K0`` (p, P m) of the unconstrained DMC law, and ``A``."""
    N, m, p = S.shape
    A = dynamic_matrix(S, P, M)
    Q = np.diag(np.tile(np.asarray(wy, float) ** 2, P))
    R = np.diag(np.tile(np.asarray(wu, float) ** 2, M))
    K = np.linalg.solve(A.T @ Q @ A + R, A.T @ Q)
    return K[:p], A


class DMCState(eqx.Module):
    yhat: jax.Array  # (N+1, m): predicted outputs for t_k, ..., t_(k+N) given the past moves
    u: jax.Array  # (p,) last applied input
    t: jax.Array


class DMC(eqx.Module):
    """DMC over step responses ``S`` (N, m, p) sampled every ``Ts`` (see module)."""

    S: jax.Array
    K0: jax.Array
    u_min: jax.Array
    u_max: jax.Array
    dt: float = eqx.field(static=True)
    P: int = eqx.field(static=True)
    M: int = eqx.field(static=True)

    def __init__(self, S, Ts, P, M, wy, wu, u_min=-np.inf, u_max=np.inf):
        S = np.asarray(S, dtype=float)
        if S.ndim != 3:
            raise ValueError(f"S must be (N, m, p) step responses, got shape {S.shape}")
        self.dt = check_dt("Ts", Ts, allow_none=False)
        self.P, self.M = int(P), int(M)
        K0, _ = dmc_gain(S, self.P, self.M, wy, wu)
        dtype = jnp.result_type(float)
        self.S = jnp.asarray(S, dtype)
        self.K0 = jnp.asarray(K0, dtype)
        p = S.shape[2]
        self.u_min = jnp.broadcast_to(jnp.asarray(u_min, dtype), (p,))
        self.u_max = jnp.broadcast_to(jnp.asarray(u_max, dtype), (p,))

    @classmethod
    def for_plant(cls, plant, Ts=1.0, N=120, P=90, M=30, wy=(1.0, 1.0), wu=(0.1, 0.1),
                  **kw):
        """DMC from ``plant.step_response`` (the dissertation's settings by default)."""
        S = plant.step_response(Ts * np.arange(1, N + 1))
        return cls(S, Ts, P, M, wy, wu, **kw)

    @property
    def n_outputs(self):
        return self.S.shape[1]

    @property
    def n_inputs(self):
        return self.S.shape[2]

    reference_order = 0

    def limits(self):
        return self.u_min, self.u_max

    def init(self, y0=0.0, u0=0.0, t0=0.0, **_):
        N, m, p = self.S.shape
        y0 = jnp.broadcast_to(jnp.asarray(y0, self.S.dtype), (m,))
        return DMCState(yhat=jnp.broadcast_to(y0, (N + 1, m)),
                        u=jnp.broadcast_to(jnp.asarray(u0, self.S.dtype), (p,)),
                        t=jnp.asarray(t0, self.S.dtype))

    def moves(self, state, y, r):
        """The first move ``du`` (p,) for measurement ``y`` and a constant reference ``r``."""
        bias = y - state.yhat[0]
        free = state.yhat[1:self.P + 1] + bias  # (P, m)
        e = (jnp.broadcast_to(r, free.shape) - free).reshape(-1)
        return self.K0 @ e

    def sim_step(self, state, y, r):
        du = self.moves(state, y, r[:, 0])
        u = jnp.clip(state.u + du, self.u_min, self.u_max)
        du = u - state.u
        yh = jnp.concatenate([state.yhat[1:], state.yhat[-1:]], axis=0)
        yh = yh + jnp.concatenate([self.S, self.S[-1:]], axis=0) @ du
        return u, DMCState(yhat=yh, u=u, t=state.t + self.dt)

    def estimate(self, state):
        return state.yhat[0]

    def aligned_estimate(self, old, new):
        return new.yhat[0]

    def total_disturbance(self, ydn, u):
        return jnp.zeros_like(ydn[0])

    def true_extended_state(self, ydn, u):
        return ydn[0]

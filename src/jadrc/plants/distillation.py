"""The Wood-Berry distillation column (6.1), first-order elements, optional dead times."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import check_dt
from .base import AbstractSampledPlant

__all__ = ["WoodBerry"]

# Wood & Berry (1973): gains, time constants (min), dead times (min); feed disturbance
K = ((12.8, -18.9), (6.6, -19.4))
T = ((16.7, 21.0), (10.9, 14.4))
THETA = ((1.0, 3.0), (7.0, 3.0))
KD = (3.8, 4.9)
TD = (14.9, 13.2)


class WoodBerry(AbstractSampledPlant):
    """``y_i = sum_j K_ij e^(-theta_ij s) / (T_ij s + 1) u_j + Kd_i / (Td_i s + 1) d``.

    Time in minutes; ``y1`` top purity, ``y2`` bottom purity (wt %), ``u1`` reflux, ``u2`` steam
    (lb/min), ``d`` the feed flow disturbance (the single disturbance input).  One state per
    element: ``x_ij' = (K_ij u_j(t - theta_ij) - x_ij) / T_ij``, ``x_di' = (Kd_i d - x_di) / Td_i``.

    ``delays=False`` (the dissertation's case) drops the dead times.  With ``delays=True`` the
    published dead times (1, 3, 7, 3 min) are delay lines of whole samples of the loop's ``dt``
    (required) in the state, shifted once per sample (:meth:`sample_input`).  ``K``, ``T``,
    ``Kd``, ``Td`` are array leaves (``K`` and ``T`` 2 x 2): sweepable and differentiable;
    ``gain_scale`` and ``tau_scale`` multiply every ``K_ij`` / ``T_ij``, ``k_scale`` and
    ``t_scale`` (4 values, order 11, 12, 21, 22) each element's (robustness studies).
    """

    K: jax.Array
    T: jax.Array
    Kd: jax.Array
    Td: jax.Array
    gain_scale: jax.Array
    tau_scale: jax.Array
    k_scale: jax.Array
    t_scale: jax.Array
    delay_steps: tuple = eqx.field(static=True)  # ((m11, m12), (m21, m22)) samples
    dt: float | None = eqx.field(static=True)

    n_inputs = 2
    n_outputs = 2
    n_disturbances = 1
    divergence_bound = 1e4
    time_unit = "min"

    def __init__(self, K=K, T=T, Kd=KD, Td=TD, gain_scale=1.0, tau_scale=1.0, k_scale=1.0,
                 t_scale=1.0, delays=False, dt=None, theta=THETA):
        dtype = jnp.result_type(float)
        self.K = jnp.asarray(K, dtype).reshape(2, 2)
        self.T = jnp.asarray(T, dtype).reshape(2, 2)
        self.Kd = jnp.asarray(Kd, dtype).reshape(2)
        self.Td = jnp.asarray(Td, dtype).reshape(2)
        self.gain_scale = jnp.asarray(gain_scale, dtype)
        self.tau_scale = jnp.asarray(tau_scale, dtype)
        self.k_scale = jnp.broadcast_to(jnp.asarray(k_scale, dtype), (4,))
        self.t_scale = jnp.broadcast_to(jnp.asarray(t_scale, dtype), (4,))
        if not isinstance(delays, bool):
            raise ValueError(f"delays must be True or False, got {delays!r}")
        if delays:
            self.dt = check_dt("dt", dt, allow_none=False)
            th = np.asarray(theta, dtype=float).reshape(2, 2)
            steps = np.rint(th / self.dt).astype(int)
            if np.any(np.abs(steps * self.dt - th) > 1e-9 * np.maximum(th, 1.0)):
                raise ValueError(f"the dead times {th.tolist()} min must be multiples of dt = "
                                 f"{self.dt}")
            self.delay_steps = tuple(tuple(int(v) for v in row) for row in steps)
        else:
            self.dt = None
            self.delay_steps = ((0, 0), (0, 0))

    @property
    def _line(self):
        """Delay-line length per input (the longest dead time on that input's column)."""
        return tuple(max(self.delay_steps[0][j], self.delay_steps[1][j]) for j in range(2))

    @property
    def n_states(self):
        return 6 + sum(self._line)

    def _elements(self, x, u):
        """Per-element inputs ``U[i, j]`` (delayed ``u_j``) from the state and the sample's u."""
        if u.shape[-1] == 4:  # already per element (from sample_input)
            return u.reshape(2, 2)
        return jnp.broadcast_to(u, (2, 2))

    def dynamics(self, t, x, u, w):
        U = self._elements(x, jnp.asarray(u))
        Kx, Tx = self.gains_and_time_constants()
        xe = x[:4].reshape(2, 2)
        dxe = (Kx * U - xe) / Tx
        dxd = (self.Kd * w[0] - x[4:6]) / self.Td
        return jnp.concatenate([dxe.reshape(-1), dxd, jnp.zeros((sum(self._line),), x.dtype)])

    def gains_and_time_constants(self):
        """The effective ``K`` and ``T`` (2 x 2) with every scale applied."""
        return (self.K * self.gain_scale * self.k_scale.reshape(2, 2),
                self.T * self.tau_scale * self.t_scale.reshape(2, 2))

    def output(self, x):
        xe = x[:4].reshape(2, 2)
        return xe.sum(axis=1) + x[4:6]

    def sample_input(self, x, u):
        """Shift the delay lines and return the per-element delayed inputs (4,)."""
        lines = self._line
        if sum(lines) == 0:
            return x, u
        u = jnp.asarray(u, x.dtype).reshape(2)
        off = 6
        bufs, new = [], [x[:6]]
        for j in range(2):
            L = lines[j]
            buf = x[off:off + L]  # [u_j(k-L), ..., u_j(k-1)]
            bufs.append(buf)
            new.append(jnp.concatenate([buf[1:], u[j:j + 1]]) if L else buf)
            off += L
        U = []
        for i in range(2):
            for j in range(2):
                m = self.delay_steps[i][j]
                L = lines[j]
                U.append(u[j] if m == 0 else bufs[j][L - m])
        return jnp.concatenate(new), jnp.stack(U)

    def output_derivatives(self, t, x, u, w, order: int):
        if sum(self._line):
            _, u = self.sample_input(x, u)
        return super().output_derivatives(t, x, u, w, order)

    def step_response(self, t):
        """Unit-step responses ``S[k, i, j]`` of ``y_i`` to ``u_j`` at times ``t`` (with the
        dead times when ``delays=True``), for the DMC model."""
        t = np.asarray(t, dtype=float)
        Kx, Tx = (np.asarray(a) for a in self.gains_and_time_constants())
        th = np.asarray(self.delay_steps, dtype=float) * (self.dt or 0.0)
        tt = t[:, None, None] - th[None]
        return np.where(tt > 0, Kx * (1 - np.exp(-np.maximum(tt, 0) / Tx)), 0.0)

    def high_frequency_gains(self):
        """``b_ij = K_ij / T_ij``: the first-order loops' input gains (b11 ~ 0.77, b22 ~ -1.35)."""
        Kx, Tx = self.gains_and_time_constants()
        return np.asarray(Kx / Tx)

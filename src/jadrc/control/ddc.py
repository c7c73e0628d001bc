"""Disturbance decoupling control (DDC): one ADRC per loop of a square MIMO plant (ch. 5).

With a predetermined pairing, loop ``i`` sees (5.2)

    y_i^(n_i) = f_i(all outputs and derivatives, other inputs, w_i) + b_ii u_i

and everything except ``b_ii u_i`` -- the coupling through the other inputs included -- is its
total disturbance, estimated by its own ESO and cancelled (5.6)-(5.11).  Each loop is a
:class:`jadrc.LADRC` of order ``n_i`` with its own ``b0_i``, ``wc_i``, ``wo_i`` and limits; only
``n_i`` and an approximate ``b_ii`` are needed.

``pairing[i]`` is the plant input driven by loop ``i`` (output ``i``); the default is the
identity.  ``input_delays[i]`` (seconds or the plant's time unit, multiples of ``dt``) feeds
loop ``i``'s ESO its control delayed by the dead time of its own channel (the delayed-input ESO
of :class:`jadrc.LADRC`).  ``b0``, ``wc``, ``wo``, ``u_min``, ``u_max`` are ``(m,)`` array leaves
(tunable, sweepable, differentiable); orders, pairing, delays and sample time are static.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import as_param, check_dt, check_positive_int
from .base import AbstractController
from .ladrc import LADRC

__all__ = ["DDC"]


def _vector(name, value, m, **kw):
    arr = as_param(name, value, **kw)
    if arr.ndim == 0:
        arr = jnp.full((m,), arr)
    if arr.shape != (m,):
        raise ValueError(f"{name} must be a number or {m} values (one per loop), got shape "
                         f"{tuple(arr.shape)}")
    return arr


class DDC(AbstractController):
    """``m`` LADRC loops over an ``m x m`` plant (see module)."""

    orders: tuple = eqx.field(static=True)
    b0: jax.Array
    wc: jax.Array
    wo: jax.Array
    u_min: jax.Array
    u_max: jax.Array
    dt: float | None = eqx.field(static=True)
    discretization: str = eqx.field(static=True)
    pairing: tuple = eqx.field(static=True)
    input_delays: tuple = eqx.field(static=True)

    def __init__(self, orders, b0, wc, wo, dt=None, discretization="zoh", u_min=-jnp.inf,
                 u_max=jnp.inf, pairing=None, input_delays=None):
        try:
            orders = tuple(orders)
        except TypeError:
            raise ValueError(f"orders must be a list of loop orders, got {orders!r}") from None
        if not orders:
            raise ValueError("orders must name at least one loop")
        self.orders = tuple(check_positive_int(f"orders[{i}]", n) for i, n in enumerate(orders))
        m = len(self.orders)
        self.b0 = _vector("b0", b0, m, nonzero=True)
        self.wc = _vector("wc", wc, m, positive=True)
        self.wo = _vector("wo", wo, m, positive=True)
        self.u_min = _vector("u_min", u_min, m, allow_inf=True)
        self.u_max = _vector("u_max", u_max, m, allow_inf=True)
        self.dt = check_dt("dt", dt)
        self.discretization = discretization
        if pairing is None:
            pairing = tuple(range(m))
        pairing = tuple(int(p) for p in pairing)
        if sorted(pairing) != list(range(m)):
            raise ValueError(f"pairing must be a permutation of 0..{m - 1} (the input each loop "
                             f"drives), got {pairing}")
        self.pairing = pairing
        if input_delays is None:
            input_delays = (0.0,) * m
        input_delays = tuple(float(d) for d in input_delays)
        if len(input_delays) != m:
            raise ValueError(f"input_delays must have {m} values (one per loop), got "
                             f"{len(input_delays)}")
        self.input_delays = input_delays
        for i in range(m):  # validates every loop (limits order, discretization, ...)
            self.loop(i)

    # -- protocol metadata --
    @property
    def n_outputs(self):
        return len(self.orders)

    @property
    def n_inputs(self):
        return len(self.orders)

    @property
    def reference_order(self):
        return max(self.orders)

    def loop(self, i) -> LADRC:
        """Loop ``i`` as a SISO :class:`LADRC`."""
        return LADRC(self.orders[i], self.b0[i], self.wc[i], self.wo[i], dt=self.dt,
                     discretization=self.discretization, u_min=self.u_min[i],
                     u_max=self.u_max[i], input_delay=self.input_delays[i])

    def _to_inputs(self, per_loop):
        out = [None] * len(self.orders)
        for i, j in enumerate(self.pairing):
            out[j] = per_loop[i]
        return jnp.stack(out)

    def limits(self):
        return self._to_inputs(list(self.u_min)), self._to_inputs(list(self.u_max))

    # -- state --
    def init(self, y0=0.0, u0=0.0, t0=0.0, *, r0=None):
        m = len(self.orders)
        y0 = jnp.broadcast_to(jnp.asarray(y0, jnp.result_type(float)), (m,))
        u0 = jnp.broadcast_to(jnp.asarray(u0, y0.dtype), (m,))
        states = []
        for i in range(m):
            ri = 0.0 if r0 is None else jnp.asarray(r0)[i, : self.orders[i] + 1]
            states.append(self.loop(i).init(y0[i], u0[self.pairing[i]], t0, r0=ri))
        return tuple(states)

    def init_bumpless(self, y, u, r=None):
        """Per loop :meth:`LADRC.init_bumpless`: take over a plant at rest at ``y`` (m,) under
        the inputs ``u`` (m, plant-input order) without a bump."""
        m = len(self.orders)
        y = jnp.broadcast_to(jnp.asarray(y, jnp.result_type(float)), (m,))
        u = jnp.broadcast_to(jnp.asarray(u, y.dtype), (m,))
        return tuple(self.loop(i).init_bumpless(y[i], u[self.pairing[i]],
                                                None if r is None else jnp.asarray(r)[i])
                     for i in range(m))

    def estimate(self, state):
        return jnp.concatenate([self.loop(i).estimate(s) for i, s in enumerate(state)])

    def aligned_estimate(self, old, new):
        return jnp.concatenate([self.loop(i).aligned_estimate(o, n)
                                for i, (o, n) in enumerate(zip(old, new))])

    def sim_step(self, state, y, r):
        """``y``: (m,), ``r``: (m, R+1) -> ``u``: (m,) in plant-input order."""
        us, new = [], []
        for i, s in enumerate(state):
            u, s = self.loop(i).step(s, y[i], r[i, : self.orders[i] + 1])
            us.append(u)
            new.append(s)
        return self._to_inputs(us), tuple(new)

    def sim_output(self, state, r):
        return self._to_inputs([self.loop(i).output(s, r[i, : self.orders[i] + 1])
                                for i, s in enumerate(state)])

    def sim_derivative(self, state, y, u, t, r=None):
        out = []
        for i, s in enumerate(state):
            ri = 0.0 if r is None else r[i, : self.orders[i] + 1]
            out.append(self.loop(i).state_derivative(s, y[i], u[self.pairing[i]], t, ri))
        return tuple(out)

    def total_disturbance(self, ydn, u):
        """Per loop ``f_i = y_i^(n_i) - b0_i u_(pairing i)``."""
        return jnp.stack([ydn[n][i] - self.b0[i] * u[self.pairing[i]]
                          for i, n in enumerate(self.orders)])

    def true_extended_state(self, ydn, u):
        f = self.total_disturbance(ydn, u)
        parts = []
        for i, n in enumerate(self.orders):
            parts += [ydn[k][i:i + 1] for k in range(n)] + [f[i:i + 1]]
        return jnp.concatenate(parts)


def relative_gains(B):
    """The relative gain array ``B * inv(B)^T`` of a square gain matrix (numpy)."""
    B = np.asarray(B, dtype=float)
    return B * np.linalg.inv(B).T

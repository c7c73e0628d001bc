"""Gain scheduling of linear ADRC: ``wc``, ``wo`` and ``b0`` (any subset) given at knots of a
scheduling variable and interpolated linearly in log space (:class:`Scheduled`).

The scheduling variable of a loop is its own reference or its own measured output, through a
first-order low-pass of time constant ``tau`` (``0``: unfiltered), sampled like the loop:
``s_k = s_(k-1) + (1 - exp(-dt / tau)) (v_k - s_(k-1))`` with ``v_k`` the sample's reference
or measurement.  At every sample the scheduled parameters are

    p(s) = sign(p) * exp(interp(s, knots, log |p_knots|))

(piecewise linear in ``log |p|`` between the knots, held constant beyond the first and the
last), and the sample is the base controller's step with those values: the ESO and control
gains follow from them as for a fixed controller.  Every knot value is an array leaf
(tunable, sweepable, differentiable; ``"wc.2"`` is knot 2 of a SISO loop's ``wc``, ``"wc.1.2"``
knot 2 of loop 1's in a DDC); a parameter that is not scheduled stays one value (``"wo"``,
``"wo.1"``).

The frozen-parameter view (:meth:`Scheduled.at`): at an operating point the scheduling
variable is constant (the reference, which the output equals at equilibrium), so the loop's
linear analysis there is that of the fixed controller with the parameters the schedule gives
there.  It says nothing about how fast the operating point may move.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import is_concrete
from .base import AbstractController
from .ddc import DDC
from .ladrc import LADRC

__all__ = ["Scheduled", "ScheduledState", "SCHEDULABLE", "VARIABLES"]

SCHEDULABLE = ("wc", "wo", "b0")
VARIABLES = ("reference", "output")


class ScheduledState(eqx.Module):
    """``inner``: the base controller's state; ``s``: the filtered scheduling variable (a scalar
    for one loop, one per loop for a DDC)."""

    inner: object
    s: jax.Array


def _log_interp(s, knots, table):
    """``sign * exp(interp(s, knots, log |table|))`` (one loop: ``knots``, ``table`` (K,))."""
    sign = jnp.sign(table[0])
    return sign * jnp.exp(jnp.interp(s, knots, jnp.log(jnp.abs(table))))


class Scheduled(AbstractController):
    """A :class:`~jadrc.LADRC` or :class:`~jadrc.DDC` whose ``wc``, ``wo`` and ``b0`` (those
    named in ``tables``) follow a schedule (see the module).

    ``knots``: the scheduling variable's values, strictly increasing, ``(K,)`` for one loop or
    ``(m, K)`` for a DDC (one row per loop, in that loop's own units); ``tables``: ``{name:
    values}`` with the same shape (a DDC's rows may also be given once for every loop), each
    value nonzero and of one sign per loop (``wc``, ``wo`` > 0); ``variable``:
    ``"reference"`` or ``"output"``; ``tau``: the scheduling variable's low-pass time constant
    (>= 0).  The base controller's other options are kept; its own ``wc``, ``wo`` and ``b0``
    are the values of the parameters that are not scheduled.
    """

    base: AbstractController
    knots: jax.Array
    wc: jax.Array
    wo: jax.Array
    b0: jax.Array
    tau: jax.Array
    variable: str = eqx.field(static=True)
    scheduled: tuple = eqx.field(static=True)

    def __init__(self, base, knots, tables, variable="reference", tau=0.0):
        if not isinstance(base, (LADRC, DDC)):
            raise ValueError(f"a schedule applies to an LADRC or a DDC, not "
                             f"{type(base).__name__}")
        if base.dt is None:
            raise ValueError("a schedule needs a discrete controller (dt set): the scheduling "
                             "variable is sampled with the loop")
        if isinstance(base, LADRC) and (base.form == "transfer_function" or base.r_tau is not None
                                        or base.td_speed is not None):
            raise ValueError("a schedule supports the positional, incremental and error forms "
                             "without a setpoint prefilter (r_tau) or tracking differentiator "
                             "(their states hold gains of one operating point)")
        if variable not in VARIABLES:
            raise ValueError(f"variable must be one of {VARIABLES}, got {variable!r}")
        if not isinstance(tables, dict) or not tables:
            raise ValueError(f"tables must name at least one of {SCHEDULABLE}, got {tables!r}")
        bad = sorted(set(tables) - set(SCHEDULABLE))
        if bad:
            raise ValueError(f"{bad[0]!r} cannot be scheduled; allowed: {', '.join(SCHEDULABLE)}")
        m = 1 if isinstance(base, LADRC) else base.n_outputs
        dtype = jnp.result_type(float)
        kn = jnp.asarray(knots, dtype)
        if m > 1 and kn.ndim == 1:
            raise ValueError(f"knots of a {m}-loop DDC: one row of knots per loop (each in its "
                             f"loop's scheduling variable), shape ({m}, K)")
        shape = (kn.shape[-1],) if m == 1 else (m, kn.shape[-1])
        if kn.shape != shape or shape[-1] < 2:
            raise ValueError(f"knots must have shape {'(K,)' if m == 1 else f'({m}, K)'} with "
                             f"K >= 2, got {tuple(kn.shape)}")
        if is_concrete(kn) and not np.all(np.diff(np.asarray(kn), axis=-1) > 0):
            raise ValueError(f"knots must be strictly increasing (per loop), got "
                             f"{np.asarray(kn).tolist()}")
        self.knots = kn
        for name in SCHEDULABLE:
            if name in tables:
                v = jnp.asarray(tables[name], dtype)
                if m > 1 and v.shape == shape[-1:]:
                    v = jnp.broadcast_to(v, shape)
                if v.shape != shape:
                    raise ValueError(f"{name}: {shape[-1]} values per loop (one per knot), "
                                     f"shape {shape}, got {tuple(v.shape)}")
                if is_concrete(v):
                    a = np.asarray(v).reshape(m, -1)
                    if not np.all(np.isfinite(a)) or np.any(a == 0) or np.any(
                            np.sign(a) != np.sign(a[:, :1])):
                        raise ValueError(f"{name}: knot values must be finite, nonzero and of "
                                         f"one sign per loop, got {a.tolist()}")
                    if name != "b0" and np.any(a <= 0):
                        raise ValueError(f"{name}: knot values must be > 0, got {a.tolist()}")
            else:
                v = jnp.asarray(getattr(base, name), dtype)
            setattr(self, name, v)
        self.tau = jnp.asarray(tau, dtype)
        if is_concrete(self.tau) and not float(np.asarray(self.tau)) >= 0:
            raise ValueError(f"tau must be >= 0 (0: the scheduling variable unfiltered), got "
                             f"{float(np.asarray(self.tau))}")
        self.variable = variable
        self.scheduled = tuple(n for n in SCHEDULABLE if n in tables)
        self.base = base

    # -- protocol metadata (the base's) --
    @property
    def dt(self):
        return self.base.dt

    @property
    def n_inputs(self):
        return self.base.n_inputs

    @property
    def n_outputs(self):
        return self.base.n_outputs

    @property
    def reference_order(self):
        return self.base.reference_order

    # -- the schedule --
    def values(self, s):
        """``{name: value}`` of the scheduled parameters at ``s`` (a scalar, or (m,))."""
        out = {}
        for name in self.scheduled:
            table = getattr(self, name)
            if table.ndim == 1:
                out[name] = _log_interp(jnp.reshape(s, ()), self.knots, table)
            else:
                out[name] = jax.vmap(_log_interp)(jnp.reshape(s, (-1,)), self.knots, table)
        return out

    def at(self, s):
        """The base controller with the schedule frozen at ``s`` (a scalar, or one value per
        loop): the fixed controller of the frozen-parameter analysis at that operating point."""
        vals = self.values(s)
        new = [vals.get(n, getattr(self, n)) for n in SCHEDULABLE]
        return eqx.tree_at(lambda c: (c.wc, c.wo, c.b0), self.base,
                           tuple(jnp.asarray(v, jnp.asarray(getattr(self.base, n)).dtype)
                                 for v, n in zip(new, SCHEDULABLE)))

    def _filter(self, s, v):
        a = jnp.where(self.tau > 0, -jnp.expm1(-self.dt / jnp.maximum(self.tau, 1e-300)), 1.0)
        return s + a.astype(s.dtype) * (v - s)

    def _variable(self, y, r):
        """The sample's unfiltered scheduling variable from ``y`` (m,) and ``r`` (m, R+1)."""
        v = r[:, 0] if self.variable == "reference" else y
        return v[0] if self.n_outputs == 1 else v

    # -- state --
    def init(self, y0=0.0, u0=0.0, t0=0.0, *, r0=None):
        dtype = jnp.result_type(float)
        m = self.n_outputs
        r = jnp.asarray(0.0 if r0 is None else r0, dtype)
        if self.variable == "reference":  # r0: a scalar, [r, r', ...] or one row per loop
            if m == 1:
                s0 = r.reshape(-1)[0]
            else:
                s0 = jnp.broadcast_to(r, (m,)) if r.ndim == 0 else jnp.reshape(r, (m, -1))[:, 0]
        else:
            s0 = jnp.reshape(jnp.asarray(y0, dtype), ()) if m == 1 else jnp.broadcast_to(
                jnp.asarray(y0, dtype), (m,))
        inner = self.at(s0).init(y0, u0, t0, r0=(0.0 if m == 1 else None) if r0 is None
                                 else r0)
        return ScheduledState(inner=inner, s=jnp.asarray(s0, dtype))

    def init_bumpless(self, y, u, r=None):
        """The base controller's bumpless start with the schedule at the switch's variable."""
        dtype = jnp.result_type(float)
        v = y if self.variable == "output" or r is None else r
        s0 = jnp.asarray(v, dtype)
        s0 = jnp.reshape(s0, (-1,))[0] if self.n_outputs == 1 else jnp.reshape(
            s0, (self.n_outputs, -1))[:, 0]
        return ScheduledState(inner=self.at(s0).init_bumpless(y, u, r), s=s0)

    def limits(self):
        return self.base.limits()

    # -- stepping --
    def sim_step(self, state, y, r):
        s = self._filter(state.s, self._variable(y, r).astype(state.s.dtype))
        u, inner = self.at(s).sim_step(state.inner, y, r)
        return u, ScheduledState(inner=inner, s=s)

    def step(self, state, y, r):
        """One sample of a SISO schedule: ``(u, new_state)`` (``y`` scalar, ``r`` a scalar or
        ``[r, ..., r^(n)]``)."""
        if self.n_outputs != 1:
            raise ValueError("step is the SISO protocol; a scheduled DDC steps with sim_step")
        dtype = state.s.dtype
        rv = jnp.zeros((self.reference_order + 1,), dtype)
        rr = jnp.asarray(r, dtype).reshape(-1)
        rv = rv.at[:rr.shape[0]].set(rr)
        u, new = self.sim_step(state, jnp.reshape(jnp.asarray(y, dtype), (1,)), rv[None])
        return u[0], new

    # -- estimates --
    def estimate(self, state):
        return self.at(state.s).estimate(state.inner)

    def aligned_estimate(self, old, new):
        return self.at(new.s).aligned_estimate(old.inner, new.inner)

    def total_disturbance(self, ydn, u):
        """With the base's ``b0`` (the saved trajectories' reference; the scheduled ``b0``
        depends on the state)."""
        return self.base.total_disturbance(ydn, u)

    def true_extended_state(self, ydn, u):
        return self.base.true_extended_state(ydn, u)

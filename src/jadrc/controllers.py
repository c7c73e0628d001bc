"""Linear ADRC control laws built on the ESO.

Control law (eq. 4.27), with reference feedforward:

    u = [ sum_{i=1..n} k_i (r^(i-1) - xhat_i) - xhat_(n+1) + r^(n) ] / b0

with ``k_i`` from ``(s + wc)^n`` (:func:`jadrc.gains.controller_gains`), clipped to
``[u_min, u_max]``.  The ESO is always fed the control actually applied (the clipped value), which
is the anti-windup of ADRC.

Every controller here follows one protocol, used by :func:`jadrc.simulate`:

* ``state = ctrl.init(y0, u0=0.0, t0=0.0)``
* discrete (``ctrl.dt`` is a number): ``u, state = ctrl.step(state, y, r)``
* continuous (``ctrl.dt is None``): ``u = ctrl.output(state, r)`` and
  ``ctrl.state_derivative(state, y, u, t)`` for an ODE solver; ``ctrl.step(state, y, r, dt=h)``
  holds ``y`` and ``u`` for ``h`` seconds and integrates the ESO by one RK4 step.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import gains as _gains
from ._validate import as_param, check_choice, check_dt, check_positive_int, is_concrete
from .observers import DISCRETIZATIONS, ESO

__all__ = ["LADRC", "LADRCState"]


class LADRCState(eqx.Module):
    """State of :class:`LADRC`: the ESO estimate, the last applied control and the time."""

    xhat: jax.Array  # [yhat, yhat', ..., yhat^(n-1), fhat]
    u: jax.Array  # last applied (clipped) control
    t: jax.Array  # time of the last update


def _as_reference(r, order, dtype):
    """``r`` as the vector ``[r, r', ..., r^(n)]``; a scalar means zero derivatives."""
    r = jnp.asarray(r, dtype)
    if r.ndim == 0:
        return jnp.zeros((order + 1,), dtype).at[0].set(r)
    r = r.reshape(-1)
    if r.shape[0] > order + 1:
        raise ValueError(f"reference must be a scalar or [r, r', ..., r^({order})] "
                         f"(at most {order + 1} values), got {r.shape[0]} values")
    return jnp.zeros((order + 1,), dtype).at[: r.shape[0]].set(r)


class LADRC(eqx.Module):
    """Linear ADRC of any order ``n >= 1``, bandwidth parameterized (Gao 2003; eq. 4.27).

    Parameters
    ----------
    order: plant order ``n`` (the ESO has ``n + 1`` states).
    b0: estimate of the input gain ``b`` (nonzero).
    wc, wo: controller and observer bandwidths (rad/s, > 0).
    dt: sample time in seconds; ``None`` gives the continuous-time controller.
    discretization: ``"zoh"`` (current observer on the exact ZOH model) or ``"euler"``.
    u_min, u_max: magnitude limits of the control (``u_min < u_max``).
    model: known model information ``h(xhat, u, t)`` for the ESO (eq. 4.3), or None.

    ``b0``, ``wc``, ``wo``, ``u_min`` and ``u_max`` are array leaves: new values never recompile
    a jitted function, and gradients flow to them.
    """

    order: int = eqx.field(static=True)
    b0: jax.Array
    wc: jax.Array
    wo: jax.Array
    u_min: jax.Array
    u_max: jax.Array
    dt: float | None = eqx.field(static=True)
    discretization: str = eqx.field(static=True)
    model: Callable | None  # a plain function or an eqx.Module (its arrays are leaves)

    def __init__(self, order, b0, wc, wo, dt=None, discretization="zoh", u_min=-jnp.inf,
                 u_max=jnp.inf, model=None):
        self.order = check_positive_int("order", order)
        self.b0 = as_param("b0", b0, nonzero=True)
        self.wc = as_param("wc", wc, positive=True)
        self.wo = as_param("wo", wo, positive=True)
        self.u_min = as_param("u_min", u_min, allow_inf=True)
        self.u_max = as_param("u_max", u_max, allow_inf=True)
        if is_concrete(u_min) and is_concrete(u_max) and bool(
                np.any(np.asarray(u_min, dtype=float) >= np.asarray(u_max, dtype=float))):
            raise ValueError(f"u_min must be < u_max, got u_min={u_min!r}, u_max={u_max!r}")
        self.dt = check_dt("dt", dt)
        self.discretization = check_choice("discretization", discretization, DISCRETIZATIONS)
        if model is not None and not callable(model):
            raise ValueError(f"model must be a callable h(xhat, u, t) or None, got {model!r}")
        self.model = model

    # -- protocol metadata --
    n_inputs = 1
    n_outputs = 1

    @property
    def reference_order(self) -> int:
        return self.order

    @property
    def eso(self) -> ESO:
        return ESO(self.order, self.wo, self.b0, self.dt, self.discretization, self.model)

    def controller_gains(self):
        return _gains.controller_gains(self.order, self.wc)

    def limits(self):
        return jnp.reshape(self.u_min, (1,)), jnp.reshape(self.u_max, (1,))

    # -- control law --
    def control(self, xhat, r):
        """Unclipped control law (4.27) from the estimate ``xhat`` and ``r = [r, ..., r^(n)]``."""
        n = self.order
        k = self.controller_gains().astype(xhat.dtype)
        u0 = sum(k[i] * (r[i] - xhat[i]) for i in range(n)) - xhat[n] + r[n]
        return u0 / self.b0

    def _clip(self, u):
        return jnp.clip(u, self.u_min, self.u_max)

    # -- state --
    def init(self, y0=0.0, u0=0.0, t0=0.0, *, xhat0=None):
        """Initial state: ``xhat = [y0, 0, ..., 0]`` (or ``xhat0``), last control ``u0``."""
        dtype = jnp.result_type(float, self.wo)
        if xhat0 is None:
            y0 = jnp.asarray(y0, dtype).reshape(())
            xhat = jnp.zeros((self.order + 1,), dtype).at[0].set(y0)
        else:
            xhat = jnp.asarray(xhat0, dtype).reshape((self.order + 1,))
        return LADRCState(xhat=xhat, u=jnp.asarray(u0, dtype).reshape(()),
                          t=jnp.asarray(t0, dtype).reshape(()))

    def estimate(self, state):
        return state.xhat

    def aligned_estimate(self, old: LADRCState, new: LADRCState):
        """The estimate the control of this sample was computed from: the corrected one (zoh)
        or the one-sample-old prediction (euler)."""
        if self.dt is not None and self.discretization == "euler":
            return old.xhat
        return new.xhat

    def step(self, state: LADRCState, y, r, dt=None):
        """One controller sample: returns ``(u, new_state)``.

        ``y`` is the measured output (scalar); ``r`` a scalar or ``[r, r', ..., r^(n)]``.
        Discrete ``zoh``: predict with the last applied control, correct with ``y``, then apply
        (4.27) to the corrected estimate.  Discrete ``euler``: apply (4.27) to the current estimate,
        then advance the ESO with ``(y, u)``.  Continuous: needs ``dt``; ``u`` from the current
        estimate, then one RK4 step of the ESO with ``y`` and ``u`` held.
        """
        dtype = state.xhat.dtype
        y = jnp.asarray(y, dtype).reshape(())
        r = _as_reference(r, self.order, dtype)
        eso = self.eso
        if self.dt is None:
            h = check_dt("dt", dt, allow_none=False)
            u = self._clip(self.control(state.xhat, r))
            xhat = _rk4(lambda x, s: eso.rhs(x, y, u, state.t + s), state.xhat, h)
            return u, LADRCState(xhat=xhat, u=u, t=state.t + h)
        if self.discretization == "zoh":
            xbar = eso.predict(state.xhat, state.u, state.t)
            xhat = eso.correct(xbar, y)
            u = self._clip(self.control(xhat, r))
            return u, LADRCState(xhat=xhat, u=u, t=state.t + self.dt)
        u = self._clip(self.control(state.xhat, r))
        xhat = eso.euler_update(state.xhat, y, u, state.t)
        return u, LADRCState(xhat=xhat, u=u, t=state.t + self.dt)

    # -- continuous-time protocol --
    def output(self, state: LADRCState, r):
        dtype = state.xhat.dtype
        return self._clip(self.control(state.xhat, _as_reference(r, self.order, dtype)))

    def state_derivative(self, state: LADRCState, y, u, t):
        dtype = state.xhat.dtype
        d = self.eso.rhs(state.xhat, jnp.asarray(y, dtype).reshape(()),
                         jnp.asarray(u, dtype).reshape(()), t)
        return LADRCState(xhat=d, u=jnp.zeros_like(state.u), t=jnp.ones_like(state.t))

    # -- vector protocol used by simulate --
    def sim_step(self, state, y, r):
        """``y``: (1,), ``r``: (1, R+1) with ``R >= order`` -> ``u``: (1,)."""
        u, state = self.step(state, y[0], r[0, : self.order + 1])
        return u.reshape((1,)), state

    def sim_output(self, state, r):
        return self.output(state, r[0, : self.order + 1]).reshape((1,))

    def sim_derivative(self, state, y, u, t):
        return self.state_derivative(state, y[0], u[0], t)

    def total_disturbance(self, ydn, u):
        """True total disturbance ``f = y^(n) - b0 u`` given ``ydn[k] = y^(k)`` (each (1,))."""
        return ydn[self.order] - self.b0 * u

    def true_extended_state(self, ydn, u):
        """The true ``[y, y', ..., y^(n-1), f]`` that the ESO estimates."""
        return jnp.concatenate([jnp.concatenate(ydn[: self.order]),
                                self.total_disturbance(ydn, u)])


def _rk4(fn, x, h):
    k1 = fn(x, 0.0)
    k2 = fn(x + 0.5 * h * k1, 0.5 * h)
    k3 = fn(x + 0.5 * h * k2, 0.5 * h)
    k4 = fn(x + h * k3, h)
    return x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)

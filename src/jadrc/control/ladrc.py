"""Linear ADRC control laws built on the ESO.

Control law (eq. 4.27), with reference feedforward:

    u = [ sum_{i=1..n} k_i (r^(i-1) - xhat_i) - xhat_(n+1) + r^(n) ] / b0

with ``k_i`` from ``(s + wc)^n`` (:func:`jadrc.control.gains.controller_gains`), clipped to
``[u_min, u_max]``.  The ESO is always fed the control actually applied (the clipped value), which
is the anti-windup of ADRC.

Every controller here follows one protocol, used by :func:`jadrc.simulate`:

* ``state = ctrl.init(y0, u0=0.0, t0=0.0)`` (``ctrl.init_bumpless(y, u, r)`` to take over a running
  loop without a jump)
* discrete (``ctrl.dt`` is a number): ``u, state = ctrl.step(state, y, r)``
* continuous (``ctrl.dt is None``): ``u = ctrl.output(state, r)`` and
  ``ctrl.state_derivative(state, y, u, t)`` for an ODE solver; ``ctrl.step(state, y, r, dt=h)``
  holds ``y`` and ``u`` for ``h`` seconds and integrates the ESO by one RK4 step.

Options of :class:`LADRC` (all inside the same jit / vmap / grad machinery): rate limit, half-gain
tuning, the incremental, error-based and transfer-function forms, Han's tracking differentiator,
nonlinear ESO and nonlinear state error feedback (``fal``), and a delayed-input ESO.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._rk4 import rk4
from .._validate import (
    as_param,
    check_bool_pair,
    check_choice,
    check_dt,
    check_positive_int,
    delay_samples,
    is_concrete,
)
from . import gains as _gains
from .base import AbstractController
from .eso import DISCRETIZATIONS, ESO, check_fal
from .forms import (
    LADRCState,
    as_reference,
    check_prefilter,
    make_state,
    observer_step,
    prefilter_step,
    transfer_function_step,
)
from .han import default_eso_alpha, default_sef_alpha, fal_normalized, tracking_differentiator_step

__all__ = ["LADRC", "LADRCState", "FORMS"]


FORMS = ("positional", "incremental", "error", "transfer_function")


class LADRC(AbstractController):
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
    rate_limit: bound on ``|du/dt|`` in units of ``u`` per second (discrete controllers):
        ``u_k = clip(clip(v_k, u_(k-1) - R dt, u_(k-1) + R dt), u_min, u_max)``; the ESO is fed
        the rate- and magnitude-limited ``u``.
    half_gain: ``(halve controller gains, halve observer gains)`` (Herbst et al., IFAC 2020).
        Controller: ``k_i -> k_i / 2`` for the feedback *and* the reference (the DC gain stays 1,
        the closed-loop polynomial becomes ``s^n + k_n/2 s^(n-1) + ... + k_1/2``, for n = 2 the
        Butterworth / LQR pair of poles ``-wc (1 +- j) / 2``); the disturbance compensation
        ``-xhat_(n+1)/b0`` and the feedforward ``r^(n)`` are not halved.  Observer: ``L -> L/2``.
    form: ``"positional"`` (default); ``"incremental"`` (velocity form: the control is
        accumulated from increments, ``v_k = v_(k-1) + dv_k``, and the extended state is never
        stored; an exact change of coordinates of the positional form, limits included);
        ``"error"`` (error-based ADRC, Madonski et al. 2019: the ESO observes ``e = y - r`` and
        the law is ``u = -(sum k_i ehat_i + ehat_(n+1)) / b0``, a one-degree-of-freedom
        controller); ``"transfer_function"`` (the discrete linear controller as a difference
        equation from ``y``, the applied ``u`` and ``r``, equal to the state-space form to
        rounding).
    td_speed, td_h: Han's tracking differentiator on the reference (discrete): ``v1`` follows
        ``r`` with acceleration at most ``td_speed``; ``[v1, v2, fhan]`` replace
        ``[r, r', r'']`` in the law (higher derivatives zero).  ``td_h`` is the filter factor
        ``h0`` (default ``dt``; larger: smoother).  The TD starts at the measured output.
    eso_fal_delta, eso_fal_alpha: Han's nonlinear ESO (see :class:`jadrc.ESO`); linear for
        innovations within ``+-delta``.
    sef_fal_delta, sef_fal_alpha: nonlinear state error feedback (NLSEF): each error
        ``rho_i - xhat_i`` passes through ``delta^(1-alpha_i) fal(., alpha_i, delta)`` (linear
        within ``+-delta``; default alphas 0.75 ... 1.5,
        :func:`jadrc.control.han.default_sef_alpha`).
    input_delay: the plant's input dead time in seconds (a multiple of ``dt``): the ESO is fed
        the control delayed by as much (Zhao & Gao's delayed-input ESO), so the estimate of ``f``
        no longer contains the delay's mismatch.
    r_tau: the 2-DOF setpoint path (discrete): the reference through ``n`` first-order lags of
        time constant ``r_tau`` (s), their derivatives fed forward
        (:func:`jadrc.control.forms.prefilter_step`); the feedback loop is unchanged.

    ``b0``, ``wc``, ``wo``, ``u_min``, ``u_max``, ``rate_limit``, ``td_speed``, ``td_h``,
    ``r_tau`` and the ``fal`` deltas are array leaves: new values never recompile a jitted
    function, and gradients flow to them.  Order, form, half-gain flags, exponents and delay
    are structure (static).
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
    rate_limit: jax.Array | None
    half_gain: tuple = eqx.field(static=True)
    form: str = eqx.field(static=True)
    td_speed: jax.Array | None
    td_h: jax.Array | None
    eso_fal_delta: jax.Array | None
    eso_fal_alpha: tuple | None = eqx.field(static=True)
    sef_fal_delta: jax.Array | None
    sef_fal_alpha: tuple | None = eqx.field(static=True)
    delay_steps: int = eqx.field(static=True)
    r_tau: jax.Array | None = None

    def __init__(self, order, b0, wc, wo, dt=None, discretization="zoh", u_min=-jnp.inf,
                 u_max=jnp.inf, model=None, rate_limit=None, half_gain=(False, False), *,
                 form="positional", td_speed=None, td_h=None, eso_fal_delta=None,
                 eso_fal_alpha=None, sef_fal_delta=None, sef_fal_alpha=None, input_delay=0.0,
                 r_tau=None):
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
        self.half_gain = check_bool_pair("half_gain", half_gain, "(halve controller gains, halve "
                                         "observer gains)")
        self.form = check_choice("form", form, FORMS)
        continuous = self.dt is None
        n = self.order

        def discrete_only(what):
            if continuous:
                raise ValueError(f"{what} needs a discrete controller (give dt)")

        self.rate_limit = None
        if rate_limit is not None:
            discrete_only("rate_limit")
            self.rate_limit = as_param("rate_limit", rate_limit, positive=True, allow_inf=True)
        self.td_speed = self.td_h = None
        if td_speed is not None:
            discrete_only("the tracking differentiator (td_speed)")
            self.td_speed = as_param("td_speed", td_speed, positive=True)
            self.td_h = as_param("td_h", self.dt if td_h is None else td_h, positive=True)
        elif td_h is not None:
            raise ValueError("td_h needs td_speed (the TD's acceleration bound)")
        self.r_tau = None if r_tau is None else check_prefilter(self, r_tau, td_speed)
        self.eso_fal_delta, self.eso_fal_alpha = check_fal(
            "eso_fal", eso_fal_delta, eso_fal_alpha, n + 1, default_eso_alpha(n))
        self.sef_fal_delta, self.sef_fal_alpha = check_fal(
            "sef_fal", sef_fal_delta, sef_fal_alpha, n, default_sef_alpha(n))
        if isinstance(input_delay, bool) or not isinstance(
                input_delay, (int, float, np.integer, np.floating)) or not input_delay >= 0:
            raise ValueError(f"input_delay must be a number of seconds >= 0, got {input_delay!r}")
        self.delay_steps = 0
        if input_delay > 0:
            discrete_only("input_delay")
            self.delay_steps = delay_samples("input_delay", input_delay, self.dt)
        if self.form != "positional":
            if model is not None:
                raise ValueError(f"form={self.form!r} supports model=None only (the known-model "
                                 f"term is defined for the positional ESO)")
            if self.delay_steps and self.form == "error":
                raise ValueError("input_delay is not supported with form='error'")
        if self.form in ("incremental", "transfer_function"):
            discrete_only(f"form={self.form!r}")
        if self.form == "transfer_function" and (self.eso_fal_delta is not None
                                                 or self.sef_fal_delta is not None):
            raise ValueError("form='transfer_function' is linear: it cannot take eso_fal_delta "
                             "or sef_fal_delta")

    # -- protocol metadata --
    n_inputs = 1
    n_outputs = 1

    @property
    def reference_order(self) -> int:
        return self.order

    @property
    def eso(self) -> ESO:
        return ESO(self.order, self.wo, self.b0, self.dt, self.discretization, self.model,
                   half_gain=self.half_gain[1], fal_delta=self.eso_fal_delta,
                   fal_alpha=self.eso_fal_alpha)

    def controller_gains(self):
        """``k_1..k_n`` of ``(s + wc)^n``, halved with ``half_gain[0]``."""
        k = _gains.controller_gains(self.order, self.wc)
        return 0.5 * k if self.half_gain[0] else k

    def limits(self):
        return jnp.reshape(self.u_min, (1,)), jnp.reshape(self.u_max, (1,))

    # -- control law --
    def _sef(self, err):
        """``sum_i k_i g_i(err_i)`` over the ``n`` state errors (``g_i`` identity when linear)."""
        k = self.controller_gains().astype(err.dtype)
        if self.sef_fal_delta is not None:
            delta = self.sef_fal_delta.astype(err.dtype)
            err = jnp.stack([fal_normalized(err[i], a, delta)
                             for i, a in enumerate(self.sef_fal_alpha)])
        return sum(k[i] * err[i] for i in range(self.order))

    def control(self, xhat, r):
        """Unclipped control law (4.27) from the estimate ``xhat`` and ``r = [r, ..., r^(n)]``
        (``form="error"``: ``xhat`` estimates ``y - r`` and ``r`` is not used)."""
        n = self.order
        if self.form == "error":
            return (self._sef(-xhat[:n]) - xhat[n]) / self.b0
        return (self._sef(r[:n] - xhat[:n]) - xhat[n] + r[n]) / self.b0

    def _limit(self, v, u_prev):
        if self.rate_limit is not None:
            du = self.rate_limit.astype(v.dtype) * self.dt
            v = jnp.clip(v, u_prev - du, u_prev + du)
        return jnp.clip(v, self.u_min, self.u_max)

    def _clip(self, u):
        return jnp.clip(u, self.u_min, self.u_max)

    # -- state --
    def _dtype(self):
        return jnp.result_type(float, self.wo)

    def init(self, y0=0.0, u0=0.0, t0=0.0, *, xhat0=None, r0=0.0):
        """Initial state: ``xhat = [y0, 0, ..., 0]`` (or ``xhat0``), last control ``u0``.

        ``form="error"``: ``xhat = [y0 - r0, 0, ..., 0]``; ``"transfer_function"``: at rest
        with ``y = y0`` and ``u = u0`` (the ESO's fixed point ``[y0, 0, ..., 0, -b0 u0]``; with
        ``u0 = 0`` the positional form's default start); ``"incremental"``: the accumulator is
        the law at ``xhat`` and the reference ``r0``.  The TD starts at ``(y0, 0)``.
        """
        dtype = self._dtype()
        n = self.order
        y0 = jnp.asarray(y0, dtype).reshape(())
        u0 = jnp.asarray(u0, dtype).reshape(())
        if xhat0 is None:
            first = y0 - as_reference(r0, n, dtype)[0] if self.form == "error" else y0
            xhat = jnp.zeros((n + 1,), dtype).at[0].set(first)
        else:
            if self.form == "transfer_function":
                raise ValueError("form='transfer_function' starts at rest: give y0 and u0, "
                                 "not xhat0")
            xhat = jnp.asarray(xhat0, dtype).reshape((n + 1,))
        return make_state(self, xhat, y0, u0, jnp.asarray(t0, dtype).reshape(()),
                                as_reference(r0, n, dtype), jnp.zeros((), dtype))

    def init_bumpless(self, y, u, r=None, *, dy=None, t0=0.0):
        """A state for switching to this controller without a bump in ``u``.

        ``y``: the running plant's output, ``dy``: its derivatives ``[y', ..., y^(n-1)]``
        (default zeros: at rest), ``u``: the control applied so far, ``r``: the reference at the
        switch (default ``y``).  The extended state is set so that the law gives exactly ``u``
        (``fhat = sum k_i g_i(r_i - x_i) + r^(n) - b0 u``; error form likewise); a plant at rest
        then sees no jump.  The transfer-function form can only start at a fixed point, so its
        first control is ``u + k_1 (r - y) / b0``: bumpless when ``r = y``.
        """
        dtype = self._dtype()
        n = self.order
        y = jnp.asarray(y, dtype).reshape(())
        u = jnp.asarray(u, dtype).reshape(())
        d = jnp.zeros((n - 1,), dtype) if dy is None else jnp.asarray(dy, dtype).reshape(-1)
        if d.shape[0] != n - 1:
            raise ValueError(f"dy must hold the {n - 1} derivatives [y', ..., y^({n - 1})], got "
                             f"{d.shape[0]} values")
        rho = as_reference(y if r is None else r, n, dtype)
        if self.td_speed is not None:  # the TD starts at the output, so its first value is y
            rho = jnp.zeros((n + 1,), dtype).at[0].set(y)
        x = jnp.concatenate([y.reshape(1), d])
        if self.form == "error":
            x = x - rho[:n]
            f = self._sef(-x) - self.b0 * u
        else:
            f = self._sef(rho[:n] - x) + rho[n] - self.b0 * u
        xhat = jnp.concatenate([x, f.reshape(1).astype(dtype)])
        state = make_state(self, xhat, y, u, jnp.asarray(t0, dtype).reshape(()), rho, d)
        if self.r_tau is not None:  # the prefilter at rest at the reference of the switch
            state = eqx.tree_at(lambda s: s.td, state, jnp.full((n,), rho[0], dtype))
        return state

    def estimate(self, state):
        """The full estimate ``[xhat_1..n, xhat_(n+1)]`` (error form: of ``y - r``; NaN for the
        transfer-function form, which has none)."""
        if self.form == "incremental":
            return self._full(state)
        if self.form == "transfer_function":
            return jnp.full(state.xhat.shape, jnp.nan, state.xhat.dtype)
        return state.xhat

    def _full(self, state):
        """Incremental form: the extended state implied by the accumulator (``v = law``)."""
        x = state.xhat
        n = self.order
        rho = state.rprev
        f = self._sef(rho[:n] - x) + rho[n] - self.b0 * state.v
        return jnp.concatenate([x, f.reshape(1)])

    def aligned_estimate(self, old: LADRCState, new: LADRCState):
        """The estimate the control of this sample was computed from: the corrected one (zoh)
        or the one-sample-old prediction (euler)."""
        if self.dt is not None and self.discretization == "euler":
            return self.estimate(old)
        return self.estimate(new)

    # -- stepping --
    def _reference(self, state, r, dtype):
        """The reference vector of the law and the new reference-shaping state (Han's TD or
        the prefilter: the state's ``td``)."""
        if self.r_tau is not None:
            return prefilter_step(self, state.td, r[0], dtype)[::-1]
        if self.td_speed is None:
            return r, None
        v1, v2, a = tracking_differentiator_step(
            state.td[0], state.td[1], r[0], self.dt, self.td_speed.astype(dtype),
            self.td_h.astype(dtype))
        rho = jnp.zeros((self.order + 1,), dtype).at[0].set(v1)
        rho = rho.at[1].set(v2)
        if self.order >= 2:
            rho = rho.at[2].set(a)
        return rho, jnp.stack([v1, v2])

    def _plant_inputs(self, state, u):
        """``(u over the last interval, u over the next interval, new buffer)`` as the ESO
        should see them (delayed by ``delay_steps`` samples)."""
        if not self.delay_steps:
            return state.u, u, None
        buf = jnp.concatenate([state.ubuf[1:], state.u.reshape(1)])
        return state.ubuf[0], buf[0], buf

    def step(self, state: LADRCState, y, r, dt=None):
        """One controller sample: returns ``(u, new_state)``.

        ``y`` is the measured output (scalar); ``r`` a scalar or ``[r, r', ..., r^(n)]``.
        Discrete ``zoh``: predict with the last applied control, correct with ``y``, then apply
        (4.27) to the corrected estimate.  Discrete ``euler``: apply (4.27) to the current estimate,
        then advance the ESO with ``(y, u)``.  Continuous: needs ``dt``; ``u`` from the current
        estimate, then one RK4 step of the ESO with ``y`` and ``u`` held.
        """
        dtype = state.u.dtype
        n = self.order
        y = jnp.asarray(y, dtype).reshape(())
        r = as_reference(r, n, dtype)
        eso = self.eso
        if self.dt is None:
            h = check_dt("dt", dt, allow_none=False)
            u = self._clip(self.control(state.xhat, r))
            ym = y - r[0] if self.form == "error" else y
            xhat = rk4(lambda s, x: eso.rhs(x, ym, u, state.t + s), state.xhat, 0.0, h)
            return u, LADRCState(xhat=xhat, u=u, t=state.t + h)
        t_new = state.t + self.dt
        rho, td = self._reference(state, r, dtype)
        u_last = self._plant_inputs(state, None)[0]
        if self.form == "transfer_function":
            return transfer_function_step(self, state, y, rho, td, t_new, dtype)
        return observer_step(self, state, y, rho, td, t_new, u_last, dtype)

    # -- continuous-time protocol --
    def output(self, state: LADRCState, r):
        dtype = state.xhat.dtype
        return self._clip(self.control(state.xhat, as_reference(r, self.order, dtype)))

    def state_derivative(self, state: LADRCState, y, u, t, r=0.0):
        """``d state / dt`` of the continuous controller (``r`` is needed by the error form)."""
        dtype = state.xhat.dtype
        y = jnp.asarray(y, dtype).reshape(())
        if self.form == "error":
            y = y - as_reference(r, self.order, dtype)[0]
        d = self.eso.rhs(state.xhat, y, jnp.asarray(u, dtype).reshape(()), t)
        return LADRCState(xhat=d, u=jnp.zeros_like(state.u), t=jnp.ones_like(state.t))

    # -- vector protocol used by simulate --
    def sim_step(self, state, y, r):
        """``y``: (1,), ``r``: (1, R+1) with ``R >= order`` -> ``u``: (1,)."""
        u, state = self.step(state, y[0], r[0, : self.order + 1])
        return u.reshape((1,)), state

    def sim_output(self, state, r):
        return self.output(state, r[0, : self.order + 1]).reshape((1,))

    def sim_derivative(self, state, y, u, t, r=None):
        rr = 0.0 if r is None else r[0, : self.order + 1]
        return self.state_derivative(state, y[0], u[0], t, rr)

    def total_disturbance(self, ydn, u):
        """True total disturbance ``f = y^(n) - b0 u`` given ``ydn[k] = y^(k)`` (each (1,))."""
        return ydn[self.order] - self.b0 * u

    def true_extended_state(self, ydn, u):
        """The true ``[y, y', ..., y^(n-1), f]`` that the ESO estimates."""
        return jnp.concatenate([jnp.concatenate(ydn[: self.order]),
                                self.total_disturbance(ydn, u)])

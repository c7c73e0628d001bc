"""A discrete PID controller in the same protocol as LADRC: the reference a process engineer
compares an ADRC against (Astrom & Hagglund, *Advanced PID Control*, 2006, ch. 3 and 13)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import as_param, check_choice, check_dt, is_concrete
from .base import AbstractController

__all__ = ["PID", "PIDState", "ANTI_WINDUP", "PID_FORMS"]

ANTI_WINDUP = ("back_calculation", "clamping", "none")
PID_FORMS = ("parallel", "series")


class PIDState(eqx.Module):
    """``i``: the integral part, ``d``: the filtered derivative part, ``ed``: the last input of
    the derivative (``c r - y``), ``u``: the last (limited) control."""

    i: jax.Array
    d: jax.Array
    ed: jax.Array
    u: jax.Array


class PID(AbstractController):
    """Discrete PID with setpoint weighting, a filtered derivative, limits and anti-windup.

    Per sample ``k`` (sample time ``dt``; ``s = sign``, the sign of the process gain):

    * ``P_k = kp (b r_k - y_k)``
    * ``D_k = a_d D_(k-1) + b_d (e_d,k - e_d,(k-1))``, ``e_d = c r - y``, with
      ``a_d = T_f / (T_f + dt)``, ``b_d = kd / (T_f + dt)`` (backward difference of
      ``kd s / (1 + T_f s)``), ``T_f = kd / (kp N)`` (``N = n_filter``, default 10)
    * ``v_k = s (P_k + I_k + D_k)``, ``u_k = clip(v_k, u_min, u_max)``
    * ``I_(k+1) = I_k + ki dt (r_k - y_k)`` plus, for ``anti_windup="back_calculation"``,
      ``(dt / T_t) s (u_k - v_k)`` with ``T_t = sqrt(T_i T_d)`` (``T_i`` for a PI, or ``tt``);
      ``"clamping"`` skips the integration while the control is limited and the error drives it
      further into the limit.

    ``form="parallel"``: ``kp, ki, kd`` (``C = kp + ki / s + kd s``).  ``form="series"``: the
    interacting form ``K (1 + 1/(T_i s)) (1 + T_d s)`` of SIMC, given as ``kp = K``,
    ``ti = T_i``, ``td = T_d`` and converted to parallel gains
    (``kp = K (1 + T_d/T_i)``, ``ki = K / T_i``, ``kd = K T_d``).  Every gain is an array leaf
    (``kp``, ``ki``, ``kd`` after conversion), >= 0 with ``kp > 0``; a process with a negative
    gain takes ``sign = -1``.
    """

    kp: jax.Array
    ki: jax.Array
    kd: jax.Array
    n_filter: jax.Array
    b: jax.Array
    c: jax.Array
    u_min: jax.Array
    u_max: jax.Array
    tt: jax.Array | None
    dt: float = eqx.field(static=True)
    anti_windup: str = eqx.field(static=True)
    sign: float = eqx.field(static=True)

    n_inputs = 1
    n_outputs = 1
    reference_order = 0

    def __init__(self, kp, ki=0.0, kd=0.0, *, dt, form="parallel", ti=None, td=None,
                 n_filter=10.0, b=1.0, c=0.0, u_min=-jnp.inf, u_max=jnp.inf,
                 anti_windup="back_calculation", tt=None, sign=1.0):
        self.dt = check_dt("dt", dt, allow_none=False)
        check_choice("form", form, PID_FORMS)
        self.anti_windup = check_choice("anti_windup", anti_windup, ANTI_WINDUP)
        kp = as_param("kp", kp, positive=True)
        if form == "series":
            if ti is None:
                raise ValueError("form='series' needs ti (the integral time T_i, s > 0)")
            ti = as_param("ti", ti, positive=True)
            td = as_param("td", 0.0 if td is None else td, nonnegative=True)
            kp, ki, kd = kp * (1 + td / ti), kp / ti, kp * td
        else:
            if ti is not None or td is not None:
                raise ValueError("ti and td belong to form='series'; the parallel form takes "
                                 "ki and kd")
            ki = as_param("ki", ki, nonnegative=True)
            kd = as_param("kd", kd, nonnegative=True)
        self.kp, self.ki, self.kd = kp, ki, kd
        self.n_filter = as_param("n_filter", n_filter, positive=True)
        self.b = as_param("b", b, nonnegative=True)
        self.c = as_param("c", c, nonnegative=True)
        self.u_min = as_param("u_min", u_min, allow_inf=True)
        self.u_max = as_param("u_max", u_max, allow_inf=True)
        if is_concrete(self.u_min) and is_concrete(self.u_max) and \
                not float(self.u_min) < float(self.u_max):
            raise ValueError(f"u_min must be < u_max, got {float(self.u_min)} and "
                             f"{float(self.u_max)}")
        self.tt = None if tt is None else as_param("tt", tt, positive=True)
        if sign not in (1, -1, 1.0, -1.0) or isinstance(sign, bool):
            raise ValueError(f"sign must be 1 or -1 (the sign of the process gain), got {sign!r}")
        self.sign = float(sign)

    # -- derived quantities
    def _dtype(self):
        return jnp.result_type(float, self.kp)

    def filter_time(self):
        """``T_f = kd / (kp N)``, s."""
        return self.kd / (self.kp * self.n_filter)

    def tracking_time(self):
        """``T_t``: ``tt``, else ``sqrt(T_i T_d)`` (``T_i`` for a PI), s."""
        if self.tt is not None:
            return self.tt
        ki = jnp.maximum(self.ki, jnp.finfo(self._dtype()).tiny)
        ti = self.kp / ki
        td = self.kd / self.kp
        # double where: sqrt's derivative at 0 is inf, and 0 * inf in the masked branch made the
        # reverse-mode gradient of a PI (kd = 0) NaN, which the step's gradient guard then
        # zeroed: a tuned PI never moved from its start
        pos = td > 0
        return jnp.where(pos, jnp.sqrt(jnp.where(pos, ti * td, 1.0)), ti)

    def _ad_bd(self):
        tf = self.filter_time()
        return tf / (tf + self.dt), self.kd / (tf + self.dt)

    def limits(self):
        return jnp.reshape(self.u_min, (1,)), jnp.reshape(self.u_max, (1,))

    # -- state
    def init(self, y0=0.0, u0=0.0, t0=0.0, *, r0=0.0):
        """At rest: the integral part holds ``u0`` (so that the first control is ``u0`` plus
        the proportional action), the derivative starts from ``c r0 - y0``."""
        dtype = self._dtype()
        y0 = jnp.asarray(y0, dtype).reshape(())
        u0 = jnp.asarray(u0, dtype).reshape(())
        r0 = jnp.asarray(r0, dtype).reshape(-1)[0]
        return PIDState(i=self.sign * u0, d=jnp.zeros((), dtype), ed=self.c * r0 - y0, u=u0)

    def init_bumpless(self, y, u, r=None, *, t0=0.0):
        """Take over a running loop: the integral part is set so that the first control is
        exactly ``u`` (plant at rest, derivative part zero)."""
        dtype = self._dtype()
        y = jnp.asarray(y, dtype).reshape(())
        u = jnp.asarray(u, dtype).reshape(())
        r = y if r is None else jnp.asarray(r, dtype).reshape(())
        i = self.sign * u - self.kp * (self.b * r - y)
        return PIDState(i=i, d=jnp.zeros((), dtype), ed=self.c * r - y, u=u)

    def step(self, state: PIDState, y, r):
        """``(u, new state)`` for the measured ``y`` and the reference ``r`` (scalars)."""
        dtype = state.i.dtype
        y = jnp.asarray(y, dtype).reshape(())
        r = jnp.asarray(r, dtype).reshape(())
        ad, bd = self._ad_bd()
        ed = self.c * r - y
        d = ad * state.d + bd * (ed - state.ed)
        v = self.sign * (self.kp * (self.b * r - y) + state.i + d)
        u = jnp.clip(v, self.u_min, self.u_max)
        e = r - y
        inc = self.ki * self.dt * e
        if self.anti_windup == "back_calculation":
            inc = inc + self.sign * (self.dt / self.tracking_time()) * (u - v)
        elif self.anti_windup == "clamping":
            push = self.sign * e
            blocked = ((v > self.u_max) & (push > 0)) | ((v < self.u_min) & (push < 0))
            inc = jnp.where(blocked, 0.0, inc)
        return u, PIDState(i=state.i + inc, d=d, ed=ed, u=u)

    # -- the vector protocol of simulate
    def sim_step(self, state, y, r):
        u, state = self.step(state, y[0], r[0, 0])
        return u.reshape((1,)), state

    def estimate(self, state):
        """A PID estimates nothing: ``[I, D]``, its two internal parts."""
        return jnp.stack([state.i, state.d])

    def total_disturbance(self, ydn, u):
        return jnp.full((1,), jnp.nan, jnp.result_type(u))

    def true_extended_state(self, ydn, u):
        """No estimate to compare with: NaN (the saved ``ext`` of a PID loop)."""
        return jnp.full((2,), jnp.nan, jnp.result_type(u))

    # -- linear analysis (limits inactive)
    def transfer_polynomials(self, dtype=None):
        """``((num_C, den), (num_F, den))`` in powers of ``z`` (highest first) of
        ``u = F r - C y``: ``C = s [kp + ki dt / (z - 1) + b_d (z - 1) / (z - a_d)]``,
        ``F = s [kp b + ki dt / (z - 1) + c b_d (z - 1) / (z - a_d)]``."""
        xp = np if dtype is None else jnp
        f = (lambda a: float(np.asarray(a))) if dtype is None else (lambda a: a)
        kp, ki, b, c = f(self.kp), f(self.ki), f(self.b), f(self.c)
        ad, bd = (f(v) for v in self._ad_bd())
        dt, s = self.dt, self.sign
        zm1 = xp.asarray([1.0, -1.0])
        zad = xp.asarray([1.0, 0.0]) - xp.asarray([0.0, 1.0]) * ad
        den = xp.convolve(zm1, zad)
        p_part = xp.convolve(zm1, zad)
        i_part = xp.concatenate([xp.zeros(1), zad * (ki * dt)])
        d_part = xp.convolve(zm1, zm1) * bd
        num_c = s * (kp * p_part + i_part + d_part)
        num_f = s * (kp * b * p_part + i_part + c * d_part)
        return (num_c, den), (num_f, den)

    def frequency_scale(self):
        """``(low, high)`` rad/s for the analysis grid: ``1 / T_i`` and ``1 / T_f``."""
        ki, kp = float(np.asarray(self.ki)), float(np.asarray(self.kp))
        lo = ki / kp if ki > 0 else 1.0 / (100 * self.dt)
        return lo, np.pi / self.dt

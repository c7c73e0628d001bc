"""Han's nonlinear ADRC functions: ``fhan`` (discrete time-optimal synthesis) and ``fal``.

J. Han, "From PID to active disturbance rejection control", IEEE TIE 56(3), 2009.

* :func:`fhan` ``(x1, x2, r, h)``: the control of the discrete double integrator
  ``x1+ = x1 + h x2``, ``x2+ = x2 + h u``, ``|u| <= r``, that brings ``(x1, x2)`` to the origin in
  the fewest steps (Han 2009, eq. 19):

      d  = r h^2,  a0 = h x2,  y = x1 + a0,  a1 = sqrt(d (d + 8 |y|))
      a2 = a0 + sign(y) (a1 - d) / 2,  sy = (sign(y + d) - sign(y - d)) / 2
      a  = (a0 + y - a2) sy + a2,      sa = (sign(a + d) - sign(a - d)) / 2
      fhan = -r (a / d - sign(a)) sa - r sign(a)

* :func:`tracking_differentiator_step`: Han's tracking differentiator (TD), eq. 20:
  ``v1+ = v1 + dt v2``, ``v2+ = v2 + dt fhan(v1 - r, v2, speed, h0)``.  ``v1`` follows ``r`` with
  acceleration at most ``speed`` (time-optimally, no overshoot); ``v2`` is its derivative and
  ``fhan`` its second derivative, so a step reference becomes a smooth one with derivatives.

* :func:`fal` ``(e, alpha, delta)``: ``e / delta^(1 - alpha)`` for ``|e| <= delta``, else
  ``|e|^alpha sign(e)`` (Han 2009, eq. 23).  jadrc uses the *normalized* form
  :func:`fal_normalized` ``delta^(1 - alpha) fal(e, alpha, delta)``, which equals ``e`` inside
  ``[-delta, delta]``: a nonlinear ESO or control law built on it coincides with the linear,
  bandwidth-parameterized one for errors smaller than ``delta`` and changes the gain only for
  larger errors (``alpha < 1``: lower gain, less peaking; ``alpha > 1``: higher gain).

All functions are elementwise, jit/vmap/grad-safe (the non-smooth points have zero-measure
subgradients; no NaN gradients at ``e = 0``).
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["fhan", "fal", "fal_normalized", "tracking_differentiator_step",
           "default_eso_alpha", "default_sef_alpha"]


def fhan(x1, x2, r, h):
    """Han's time-optimal synthesis function (eq. 19 of Han 2009); ``|fhan| <= r``."""
    d = r * h * h
    a0 = h * x2
    y = x1 + a0
    a1 = jnp.sqrt(d * (d + 8.0 * jnp.abs(y)))
    a2 = a0 + jnp.sign(y) * (a1 - d) / 2.0
    sy = (jnp.sign(y + d) - jnp.sign(y - d)) / 2.0
    a = (a0 + y - a2) * sy + a2
    sa = (jnp.sign(a + d) - jnp.sign(a - d)) / 2.0
    return -r * (a / d - jnp.sign(a)) * sa - r * jnp.sign(a)


def tracking_differentiator_step(v1, v2, r, dt, speed, h0):
    """One sample of Han's TD: returns ``(v1_new, v2_new, accel)`` with ``accel = fhan(...)``."""
    a = fhan(v1 - r, v2, speed, h0)
    return v1 + dt * v2, v2 + dt * a, a


def fal(e, alpha, delta):
    """Han's ``fal(e, alpha, delta)`` (eq. 23): linear of slope ``delta^(alpha-1)`` inside
    ``|e| <= delta``, ``|e|^alpha sign(e)`` outside."""
    return fal_normalized(e, alpha, delta) * delta ** (alpha - 1.0)


def fal_normalized(e, alpha, delta):
    """``delta^(1 - alpha) fal(e, alpha, delta)``: equal to ``e`` for ``|e| <= delta`` and to
    ``delta (|e| / delta)^alpha sign(e)`` outside (continuous at ``|e| = delta``)."""
    ae = jnp.abs(e)
    safe = jnp.maximum(ae, delta)  # keeps the power's gradient finite in the linear branch
    outer = delta * (safe / delta) ** alpha * jnp.sign(e)
    return jnp.where(ae <= delta, e, outer)


def default_eso_alpha(order: int) -> tuple:
    """Han's exponents of the nonlinear ESO: ``alpha_i = 2^-(i-1)``, i.e. (1, 0.5, 0.25, ...)
    for the ``order + 1`` observer states (the first correction is linear)."""
    return tuple(0.5 ** i for i in range(order + 1))


def default_sef_alpha(order: int) -> tuple:
    """Exponents of the nonlinear state error feedback (``0 < alpha_1 < 1 < alpha_n``, Han 2009
    section IV): 0.75 for the position error rising linearly to 1.5 for the highest derivative;
    (0.75,) for ``order = 1``."""
    if order == 1:
        return (0.75,)
    return tuple(0.75 + 0.75 * i / (order - 1) for i in range(order))

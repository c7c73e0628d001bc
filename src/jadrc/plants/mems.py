"""The Z-axis vibratory MEMS gyroscope (7.1)-(7.2), Berkeley parameters (dissertation §7.5)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._validate import as_param
from .base import AbstractPlant

__all__ = ["MEMSGyro", "LENGTH_UNIT", "MASS"]

#: metres per simulation unit of ``x`` and ``y``: ``A = 50`` units stands for 1 um (§7.5, [90])
LENGTH_UNIT = 1e-6 / 50
#: proof mass in kg (§7.5)
MASS = 2e-9


class MEMSGyro(AbstractPlant):
    """``x'' = -(2 zeta wn x' + wn^2 x + wxy y - 2 Omega y') + b ud + w_x``,
    ``y'' = -(2 zeta_y wy y' + wy^2 y + wxy x + 2 Omega x') + b us + w_y``.

    State ``[x, x', y, y']`` in simulation units (one unit of length is :data:`LENGTH_UNIT` =
    2e-8 m, so the drive amplitude A = 50 is 1 um), time in seconds; inputs ``[ud, us]`` in the
    dissertation's control units (``b = bx = by = K / m = 4.169e8`` units/s^2 per unit of
    control); outputs ``[x, y]``.  The two disturbance inputs ``w = [w_x, w_y]`` are
    accelerations in units/s^2 (the mechanical-thermal noise forces ``F / (m LENGTH_UNIT)``, see
    :mod:`jadrc.apps.gyro`).  The rotation rate is ``Omega(t) = omega0 sin(2 pi f_rate t)`` (rad/s).

    Defaults are the Berkeley Z-axis gyroscope of §7.5: ``wn = 81681.4``, ``wy = 80864.6``
    rad/s, ``zeta = 4.5455e-5``, ``zeta_y = 3.125e-4``, ``wxy = 6000`` rad^2/s^2, ``K = 0.8338``,
    ``m = 2e-9`` kg; ``omega0 = 0.1`` rad/s, ``f_rate = 50`` Hz.  ``wn_scale``, ``wy_scale`` and
    ``wxy_scale`` multiply the nominal values (the perturbed plant of Figs. 19-21 is 1.1, 1.2,
    1.2).  All parameters are array leaves (sweepable, differentiable).
    """

    wn: jax.Array
    wy: jax.Array
    zeta: jax.Array
    zeta_y: jax.Array
    wxy: jax.Array
    b: jax.Array
    omega0: jax.Array
    f_rate: jax.Array
    wn_scale: jax.Array
    wy_scale: jax.Array
    wxy_scale: jax.Array

    n_states = 4
    n_inputs = 2
    n_outputs = 2
    n_disturbances = 2
    divergence_bound = 1e10

    def __init__(self, wn=81681.4, wy=80864.6, zeta=4.5455e-5, zeta_y=3.125e-4, wxy=6000.0,
                 b=0.8338 / MASS, omega0=0.1, f_rate=50.0, wn_scale=1.0, wy_scale=1.0,
                 wxy_scale=1.0):
        self.wn = as_param("wn", wn, positive=True)
        self.wy = as_param("wy", wy, positive=True)
        self.zeta = as_param("zeta", zeta)
        self.zeta_y = as_param("zeta_y", zeta_y)
        self.wxy = as_param("wxy", wxy)
        self.b = as_param("b", b, nonzero=True)
        self.omega0 = as_param("omega0", omega0)
        self.f_rate = as_param("f_rate", f_rate)
        self.wn_scale = as_param("wn_scale", wn_scale, positive=True)
        self.wy_scale = as_param("wy_scale", wy_scale, positive=True)
        self.wxy_scale = as_param("wxy_scale", wxy_scale)

    @classmethod
    def perturbed(cls, **kw):
        """The plant of Figs. 19-21: ``wn`` +10 %, ``wy`` +20 %, ``wxy`` +20 %."""
        kw = {"wn_scale": 1.1, "wy_scale": 1.2, "wxy_scale": 1.2, **kw}
        return cls(**kw)

    def rate(self, t):
        """The true rotation rate ``Omega(t)`` in rad/s."""
        return self.omega0 * jnp.sin(2 * jnp.pi * self.f_rate * t)

    def coriolis_quadrature(self, t, state):
        """``q = wxy x + 2 Omega x'`` (7.12): what the sense axis is driven by."""
        return self.wxy * self.wxy_scale * state[0] + 2 * self.rate(t) * state[1]

    def dynamics(self, t, x, u, w):
        wn = self.wn * self.wn_scale
        wy = self.wy * self.wy_scale
        wxy = self.wxy * self.wxy_scale
        om = self.rate(t)
        p, v, q, s = x[0], x[1], x[2], x[3]
        a_x = -(2 * self.zeta * wn * v + wn**2 * p + wxy * q - 2 * om * s) + self.b * u[0] + w[0]
        a_y = -(2 * self.zeta_y * wy * s + wy**2 * q + wxy * p + 2 * om * v) + self.b * u[1] + w[1]
        return jnp.stack([v, a_x, s, a_y])

    def output(self, x):
        return jnp.stack([x[0], x[2]])

"""An ECP Model 220-like motion stage (dissertation §3.3.2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .._validate import as_param
from .base import AbstractPlant

__all__ = ["MotionStage"]


class MotionStage(AbstractPlant):
    """DC brushless servo stage ``J y'' = Ku dz(u) - c y' - Fc tanh(y'/v_s) + tau_d``.

    The ECP 220's parameters are not in the dissertation; these are chosen to be physically
    plausible for a desktop servo and to give the nominal input gain ``b = Ku / J = 25`` used
    there (b0 = 25):

    * ``J0 = 0.02 kg m^2`` nominal inertia, scaled by ``inertia_scale`` (Fig. 5 uses 2);
    * ``Ku = 0.5 N m / V`` drive and motor torque constant;
    * ``c = 0.01 N m s/rad`` viscous friction (mechanical time constant J/c = 2 s);
    * ``Fc = 0.02 N m`` Coulomb friction, smoothed by ``tanh(y'/v_s)``, ``v_s = 0.01 rad/s``
      (smooth so gradients exist);
    * drive dead zone ``±0.5 V``: ``dz(u) = u - clip(u, -0.5, 0.5)``.

    The controller's ±3.5 V output limit belongs to the controller (``u_min``/``u_max``).  The
    disturbance input ``w[0]`` is an external torque in N m; ``peak_torque = Ku (3.5 - 0.5)``
    (1.5 N m) is the scale of the "15 % torque disturbance" of Fig. 5.
    """

    J0: jax.Array
    inertia_scale: jax.Array
    Ku: jax.Array
    viscous: jax.Array
    coulomb: jax.Array
    coulomb_velocity: jax.Array
    dead_zone: jax.Array

    n_states = 2
    n_inputs = 1
    n_outputs = 1
    n_disturbances = 1
    divergence_bound = 1e6

    def __init__(self, inertia_scale=1.0, J0=0.02, Ku=0.5, viscous=0.01, coulomb=0.02,
                 coulomb_velocity=0.01, dead_zone=0.5):
        self.inertia_scale = as_param("inertia_scale", inertia_scale, positive=True)
        self.J0 = as_param("J0", J0, positive=True)
        self.Ku = as_param("Ku", Ku, nonzero=True)
        self.viscous = as_param("viscous", viscous)
        self.coulomb = as_param("coulomb", coulomb)
        self.coulomb_velocity = as_param("coulomb_velocity", coulomb_velocity, positive=True)
        self.dead_zone = as_param("dead_zone", dead_zone)

    @property
    def inertia(self):
        return self.J0 * self.inertia_scale

    @property
    def b(self):
        """Input gain ``Ku / J`` (25 /(V s^2) at the nominal inertia)."""
        return self.Ku / self.inertia

    @property
    def peak_torque(self):
        return self.Ku * (3.5 - self.dead_zone)

    def dynamics(self, t, x, u, w):
        v = x[1]
        drive = u[0] - jnp.clip(u[0], -self.dead_zone, self.dead_zone)
        torque = (self.Ku * drive - self.viscous * v
                  - self.coulomb * jnp.tanh(v / self.coulomb_velocity) + w[0])
        return jnp.stack([v, torque / self.inertia])

    def output(self, x):
        return x[:1]

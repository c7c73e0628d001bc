"""The nonlinear continuous stirred tank reactor (6.4) of ch. 6 (Roffel & Betlem 2004)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from .base import AbstractPlant

__all__ = ["CSTR"]


class CSTR(AbstractPlant):
    """Irreversible exothermic first-order reaction A -> B in a cooled, constant-volume tank.

    State ``x = [CA, T, Tj]`` (kg/m^3, K, K), input ``u = [Fin, Fw]`` (feed m^3/s, coolant
    kg/s), outputs ``y1 = (CA_in - CA) / CA_in`` (conversion) and ``y2 = T`` (6.4)::

        CA' = -r CA + Fin (CA_in - CA) / V
        T'  = (-MH r CA + U A (Tj - T)) / (rho Cp) + Fin (Tin - T) / V
        Tj' = U A (T - Tj) / (Vj rho_w Cp_w) + Fw (Tw - Tj) / (Vj rho_w)
        r   = k0 exp(-E / (R T))

    Parameters as in the dissertation's Table I, with the powers of ten of ``k0`` and ``E`` the
    table lost restored (``k0 = 4.108e8 1/s``, ``E = 6.14e4 J/mol``; checked in
    ``tests/test_ddc.py``: steady states at conversion 0.5-0.8 and T 300-315 K for Fin 0.005-0.01
    and Fw 4-8, and the input gains b11 ~ -0.5, b22 ~ -0.05 that the DDC's b0 assume).
    The temperature has relative degree 2 from Fw (through Tj): loop orders 1 and 2.
    Every parameter is an array leaf.  ``w`` (2 disturbances) adds to the feed temperature and
    the coolant temperature (K).
    """

    V: jax.Array
    CA_in: jax.Array
    k0: jax.Array
    E: jax.Array
    R: jax.Array
    rho: jax.Array
    Cp: jax.Array
    Tin: jax.Array
    U: jax.Array
    A: jax.Array
    MH: jax.Array
    Vj: jax.Array
    rho_w: jax.Array
    Cp_w: jax.Array
    Tw: jax.Array

    n_states = 3
    n_inputs = 2
    n_outputs = 2
    n_disturbances = 2
    divergence_bound = 1e4

    def __init__(self, V=1.0, CA_in=866.0, k0=4.108e8, E=6.14e4, R=8.314, rho=866.0, Cp=1.791,
                 Tin=293.0, U=30.0, A=50.0, MH=-140.0, Vj=0.2, rho_w=998.0, Cp_w=4.181,
                 Tw=290.0):
        dtype = jnp.result_type(float)
        for name, v in dict(V=V, CA_in=CA_in, k0=k0, E=E, R=R, rho=rho, Cp=Cp, Tin=Tin, U=U, A=A,
                            MH=MH, Vj=Vj, rho_w=rho_w, Cp_w=Cp_w, Tw=Tw).items():
            setattr(self, name, jnp.asarray(v, dtype))

    def operating_guess(self, y):
        """``(x, u)`` to start the search for the equilibrium with outputs ``y`` from: the
        concentration and temperature that ``y`` fixes, the jacket at the reactor's temperature,
        mid-range flows (Fin 0.0075 m^3/s, Fw 6 kg/s)."""
        y = jnp.asarray(y)
        x = jnp.stack([self.CA_in * (1 - y[0]), y[1], y[1] - 1.0])
        return x, jnp.asarray([0.0075, 6.0], x.dtype)

    def rate(self, T):
        return self.k0 * jnp.exp(-self.E / (self.R * T))

    def dynamics(self, t, x, u, w):
        CA, T, Tj = x[0], x[1], x[2]
        Fin, Fw = u[0], u[1]
        r = self.rate(T)
        dCA = -r * CA + Fin * (self.CA_in - CA) / self.V
        dT = ((-self.MH * r * CA + self.U * self.A * (Tj - T)) / (self.rho * self.Cp)
              + Fin * (self.Tin + w[0] - T) / self.V)
        dTj = (self.U * self.A * (T - Tj) / (self.Vj * self.rho_w * self.Cp_w)
               + Fw * (self.Tw + w[1] - Tj) / (self.Vj * self.rho_w))
        return jnp.stack([dCA, dT, dTj])

    def output(self, x):
        return jnp.stack([(self.CA_in - x[0]) / self.CA_in, x[1]])

    def steady_state(self, Fin, Fw, guess=(300.0, 310.0, 300.0), iterations=60):
        """The equilibrium ``x`` for constant inputs (Newton's method from ``guess``, one
        compiled loop: traceable and differentiable)."""
        u = jnp.asarray([Fin, Fw], jnp.result_type(float))
        return _newton(self, u, jnp.asarray(guess, u.dtype), iterations)

    def initial_state(self, y0=None):
        return self.steady_state(0.0075, 7.0)


@partial(jax.jit, static_argnames="iterations")
def _newton(plant, u, x, iterations):
    w = jnp.zeros(2, u.dtype)
    f = lambda z: plant.dynamics(0.0, z, u, w)  # noqa: E731
    return jax.lax.fori_loop(0, iterations,
                             lambda _, z: z - jnp.linalg.solve(jax.jacfwd(f)(z), f(z)), x)

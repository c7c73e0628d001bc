"""The controller protocol that :func:`jadrc.simulate` drives, as an abstract base class.

A custom controller subclasses :class:`AbstractController` (equinox's abstract/final rule: the
base declares, concrete classes implement) and implements the abstract methods; the hooks with
defaults may be overridden.  Shapes: ``m`` outputs, ``p`` inputs, ``R = reference_order``.

* discrete controllers (``dt`` a number) implement :meth:`sim_step`; continuous ones
  (``dt is None``) :meth:`sim_output` and :meth:`sim_derivative`;
* :meth:`estimate` / :meth:`aligned_estimate`, :meth:`total_disturbance` and
  :meth:`true_extended_state` feed the saved trajectories (``save="full"``).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax


class AbstractController(eqx.Module):
    """Base of every controller that :func:`jadrc.simulate` can close a loop with."""

    dt: eqx.AbstractVar[float | None]
    #: plant inputs ``p`` driven, plant outputs ``m`` measured, and the highest reference
    #: derivative ``R`` used (class attributes, static fields or properties)
    n_inputs: eqx.AbstractVar[int]
    n_outputs: eqx.AbstractVar[int]
    reference_order: eqx.AbstractVar[int]

    # -- state --
    @abc.abstractmethod
    def init(self, y0=0.0, u0=0.0, t0=0.0, *, r0=0.0):
        """The initial controller state for the output ``y0`` and the last control ``u0``."""

    @abc.abstractmethod
    def limits(self) -> tuple[jax.Array, jax.Array]:
        """``(u_min, u_max)``, each (p,)."""

    # -- stepping --
    def sim_step(self, state, y: jax.Array, r: jax.Array):
        """Discrete controllers: ``y`` (m,), ``r`` (m, R+1) -> ``(u (p,), new state)``."""
        raise NotImplementedError(f"{type(self).__name__} is continuous (dt=None): it has no "
                                  f"sim_step")

    def sim_output(self, state, r: jax.Array) -> jax.Array:
        """Continuous controllers: the control ``u`` (p,) of ``state``."""
        raise NotImplementedError(f"{type(self).__name__} is discrete: it has no sim_output")

    def sim_derivative(self, state, y, u, t, r=None):
        """Continuous controllers: ``d state / dt`` (a pytree like ``state``)."""
        raise NotImplementedError(f"{type(self).__name__} is discrete: it has no "
                                  f"sim_derivative")

    # -- estimates (saved trajectories) --
    @abc.abstractmethod
    def estimate(self, state) -> jax.Array:
        """The controller's estimate vector of ``state`` (e.g. the ESO's ``xhat``)."""

    def aligned_estimate(self, old, new) -> jax.Array:
        """The estimate the control of this sample was computed from (default: the new one)."""
        return self.estimate(new)

    @abc.abstractmethod
    def total_disturbance(self, ydn, u) -> jax.Array:
        """The true total disturbance from the output derivatives ``ydn`` and ``u``."""

    @abc.abstractmethod
    def true_extended_state(self, ydn, u) -> jax.Array:
        """The true value of what :meth:`estimate` estimates."""

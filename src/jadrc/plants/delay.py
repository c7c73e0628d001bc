"""Input dead time: a wrapper that delays a plant's control input by whole samples."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._validate import check_dt, delay_samples
from .base import AbstractPlant, AbstractSampledPlant

__all__ = ["InputDelay"]


class InputDelay(AbstractSampledPlant):
    """``plant`` driven by ``u(t - delay)``: a delay line of ``m = delay / dt`` samples.

    The loop holds each control sample for ``dt`` (ZOH), so a dead time of whole samples is exact:
    over ``[t_k, t_(k+1))`` the plant receives ``u_(k-m)`` (zero before ``t = 0``, or the
    ``u0`` given to :meth:`initial_state`).  The line is the last ``m * n_inputs`` entries of the
    state vector (derivative zero; :func:`jadrc.simulate` shifts it once per sample through
    :meth:`sample_input`); ``output``, sizes and parameters are the wrapped plant's.
    ``dt`` must be the loop's sample time (``simulate`` checks it).
    """

    plant: AbstractPlant
    delay: float = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    steps: int = eqx.field(static=True)

    def __init__(self, plant, delay, dt):
        if not isinstance(plant, AbstractPlant):
            raise ValueError(f"plant must be a jadrc plant, got {plant!r}")
        self.dt = check_dt("dt", dt, allow_none=False)
        if isinstance(delay, bool) or not isinstance(delay, (int, float)) or not delay > 0:
            raise ValueError(f"delay must be a number of seconds > 0, got {delay!r}")
        self.delay = float(delay)
        self.steps = delay_samples("delay", self.delay, self.dt)
        self.plant = plant

    @property
    def time_unit(self):
        return self.plant.time_unit

    @property
    def divergence_bound(self):
        return self.plant.divergence_bound

    @property
    def n_inputs(self):
        return self.plant.n_inputs

    @property
    def n_outputs(self):
        return self.plant.n_outputs

    @property
    def n_disturbances(self):
        return self.plant.n_disturbances

    @property
    def n_states(self):
        return self.plant.n_states + self.steps * self.plant.n_inputs

    def _split(self, x):
        n = self.plant.n_states
        return x[:n], x[n:].reshape((self.steps, self.plant.n_inputs))

    def dynamics(self, t, x, u, w):
        xp, _ = self._split(x)
        return jnp.concatenate([self.plant.dynamics(t, xp, u, w),
                                jnp.zeros((self.steps * self.plant.n_inputs,), x.dtype)])

    def output(self, x):
        return self.plant.output(self._split(x)[0])

    def sample_input(self, x, u):
        """Shift the line by one sample: returns ``(x with u appended, u_(k-m))``."""
        xp, line = self._split(x)
        u = jnp.asarray(u, x.dtype).reshape((self.plant.n_inputs,))
        line = jnp.concatenate([line[1:], u[None]], axis=0)
        return jnp.concatenate([xp, line.reshape(-1)]), self._split(x)[1][0]

    def initial_state(self, y0=None, u0=0.0):
        xp = self.plant.initial_state(y0)
        line = jnp.full((self.steps * self.plant.n_inputs,), u0, xp.dtype)
        return jnp.concatenate([xp, line])

    def with_state(self, xp, u0=0.0):
        """The full state from a state of the wrapped plant and a constant past input."""
        xp = jnp.asarray(xp, jnp.result_type(float)).reshape((self.plant.n_states,))
        return jnp.concatenate([xp, jnp.full((self.steps * self.plant.n_inputs,), u0, xp.dtype)])

    def parameter_names(self):
        """The wrapped plant's parameters (the delay is structure)."""
        return self.plant.parameter_names()

    def param_bounds(self):
        return self.plant.param_bounds()

    def bounds_hint(self, name):
        return self.plant.bounds_hint(name)

    def with_params(self, names, values):
        """The wrapped plant's parameters set (the delay line is unchanged)."""
        return eqx.tree_at(lambda o: o.plant, self, self.plant.with_params(names, values))

    def output_derivatives(self, t, x, u, w, order: int):
        """Derivatives with the input the plant actually receives now (``u_(k-m)``)."""
        xp, line = self._split(x)
        return self.plant.output_derivatives(t, xp, line[0], w, order)

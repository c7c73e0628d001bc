"""The plant protocol: pure continuous-time dynamics with parameters as array leaves."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp


class Plant(eqx.Module):
    """Base class of continuous-time plants ``x' = dynamics(t, x, u, w)``, ``y = output(x)``.

    Shapes: ``x`` (n_states,), ``u`` (n_inputs,), ``w`` (n_disturbances,), ``y`` (n_outputs,).
    Parameters are array leaves, so a batch of parameter variations is a ``vmap`` over the pytree
    and new values never recompile.  Subclasses set the four sizes (class attributes or
    properties) and implement :meth:`dynamics` and :meth:`output`.

    ``divergence_bound``: a state or output whose magnitude exceeds it marks a simulation as
    diverged (the run is frozen from there on rather than overflowing to NaN).
    """

    divergence_bound = 1e6

    def dynamics(self, t, x, u, w):  # pragma: no cover - abstract
        raise NotImplementedError

    def output(self, x):  # pragma: no cover - abstract
        raise NotImplementedError

    def initial_state(self, y0=None):
        """A state at rest; chain-of-integrator plants put ``y0`` in the output state."""
        dtype = jnp.result_type(float)
        x = jnp.zeros((self.n_states,), dtype)
        if y0 is not None:
            x = x.at[0].set(jnp.asarray(y0, dtype).reshape(()))
        return x

    def output_derivatives(self, t, x, u, w, order: int):
        """``[y, y', ..., y^(order)]`` at ``(t, x)`` with ``u`` and ``w`` held constant.

        Computed exactly as Lie derivatives along ``dynamics`` (nested jvp).  For an output of
        relative degree ``>= order`` this is the true ``y^(order)``; derivatives of ``u`` and ``w``
        are not included.
        """
        fns = [self.output]
        for _ in range(order):
            prev = fns[-1]

            def nxt(xx, prev=prev):
                return jax.jvp(prev, (xx,), (self.dynamics(t, xx, u, w),))[1]

            fns.append(nxt)
        return [f(x) for f in fns]

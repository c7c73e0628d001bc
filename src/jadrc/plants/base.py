"""The plant protocol as abstract base classes: pure continuous-time dynamics with parameters as
array leaves, and an optional discrete part (delay lines) stepped once per sample."""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from .._deprecated import aliases
from .._params import param_names, set_params


class AbstractPlant(eqx.Module):
    """Base of continuous-time plants ``x' = dynamics(t, x, u, w)``, ``y = output(x)``.

    Shapes: ``x`` (n_states,), ``u`` (n_inputs,), ``w`` (n_disturbances,), ``y`` (n_outputs,).
    Parameters are array leaves, so a batch of parameter variations is a ``vmap`` over the pytree
    and new values never recompile.  Subclasses give the four sizes (class attributes or
    properties) and implement :meth:`dynamics` and :meth:`output`; the other hooks have
    defaults.

    ``divergence_bound``: a state or output whose magnitude exceeds it marks a simulation as
    diverged (the run is frozen from there on rather than overflowing to NaN).  ``dt``: the
    sample time of a discrete part (:class:`AbstractSampledPlant`), ``None`` for none.
    """

    divergence_bound = 1e6
    dt = None
    #: the unit of its time (and of ``dt``, dead times and time constants): figures' axes
    time_unit = "s"

    # the sizes n_states, n_inputs, n_outputs, n_disturbances: class attributes, static fields
    # or properties of the subclass (not declared here: a declared field would make a plain
    # class attribute of a subclass without its own __init__ a required argument); checked at
    # construction
    def __check_init__(self):
        for name in ("n_states", "n_inputs", "n_outputs", "n_disturbances"):
            v = getattr(self, name, None)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise TypeError(f"{type(self).__name__}: a plant must give {name} (an integer "
                                f">= 0, e.g. the class attribute {name} = 1), got {v!r}")

    @abc.abstractmethod
    def dynamics(self, t, x: jax.Array, u: jax.Array, w: jax.Array) -> jax.Array:
        """``x'`` (n_states,)."""

    @abc.abstractmethod
    def output(self, x: jax.Array) -> jax.Array:
        """``y`` (n_outputs,)."""

    # -- hooks with defaults --
    def sample_input(self, x: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Once per sample, before the integration: ``(x, u)`` with the discrete part of the
        state advanced and the input the continuous part sees (default: unchanged)."""
        return x, u

    def eso_model(self, level: str, b0=1.0):
        """Known model information ``h(xhat, u, t)`` for the ESO (eq. 4.3) at ``level``
        (``"none"``, ``"partial"``, ``"complete"``); plants without any raise ``ValueError``."""
        raise ValueError(f"plant {type(self).__name__} provides no model information for the "
                         f"ESO; use model_info = 'none'")

    @property
    def disturbance_matrix(self) -> jax.Array | None:
        """``E`` of ``x' = ... + E w`` for a plant linear in ``w`` (default None: unknown)."""
        return None

    def parameter_names(self) -> list[str]:
        """The addressable scalar parameters (``name`` or ``name.i``, 1-based)."""
        return param_names(self)

    def param_bounds(self) -> dict:
        """``{name: (low, high)}`` of parameters whose range the plant's structure fixes (e.g.
        a dead time within its delay line); variations outside are refused (default: none)."""
        return {}

    def bounds_hint(self, name: str) -> str:
        """How to widen the structural range of ``name`` (appended to the error; default none)."""
        return ""

    def check_range(self, name: str, vmin: float, vmax: float) -> None:
        """Raise ValueError when values of ``name`` in ``[vmin, vmax]`` leave
        :meth:`param_bounds` (the one check of robust batches and sweeps)."""
        lo, hi = self.param_bounds().get(name, (-float("inf"), float("inf")))
        if vmin < lo or vmax > hi:
            raise ValueError(f"values in [{vmin:g}, {vmax:g}] leave the plant's allowed "
                             f"[{lo:g}, {hi:g}]{self.bounds_hint(name)}")

    def with_params(self, names, values) -> AbstractPlant:
        """This plant with the parameters ``names`` set to ``values`` (traced values welcome:
        the one variation mechanism of tuning, sweeps and robust batches)."""
        return set_params(self, names, values)

    def initial_state(self, y0=None) -> jax.Array:
        """A state at rest; chain-of-integrator plants put ``y0`` in the output state."""
        dtype = jnp.result_type(float)
        x = jnp.zeros((self.n_states,), dtype)
        if y0 is not None:
            x = x.at[0].set(jnp.asarray(y0, dtype).reshape(()))
        return x

    def output_derivatives(self, t, x, u, w, order: int) -> list[jax.Array]:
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


class AbstractSampledPlant(AbstractPlant):
    """A plant with a discrete part sampled at the loop's ``dt`` (e.g. an input delay line):
    :meth:`sample_input` must be implemented."""

    dt: eqx.AbstractVar[float | None]

    @abc.abstractmethod
    def sample_input(self, x: jax.Array, u: jax.Array) -> tuple[jax.Array, jax.Array]: ...


# the name used before the abstract bases (one minor version, with a DeprecationWarning)
__getattr__ = aliases(globals(), {"Plant": "AbstractPlant"})

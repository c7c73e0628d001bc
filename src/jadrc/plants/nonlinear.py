"""Chain-of-integrators plants ``y^(n) = f(y, ..., y^(n-1), w, t) + b u``, and eq. 3.7."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._validate import as_param, check_positive_int
from .base import AbstractPlant

__all__ = ["ChainPlant", "Nonlinear37", "Nonlinear37Model"]


class ChainPlant(AbstractPlant):
    """``y^(n) = f(x, w, t, params) + b u`` with state ``x = [y, y', ..., y^(n-1)]``.

    ``f`` is a user function (static); ``params`` any pytree of array leaves passed to it (so it
    can be batched and differentiated); ``b`` the true input gain.  ``n_disturbances`` sizes the
    disturbance vector ``w`` given to ``f``.
    """

    order: int = eqx.field(static=True)
    f: Callable = eqx.field(static=True)
    b: jax.Array
    params: Any
    n_disturbances: int = eqx.field(static=True)

    def __init__(self, order, f, b=1.0, params=None, n_disturbances=1):
        self.order = check_positive_int("order", order)
        if not callable(f):
            raise ValueError(f"f must be a callable f(x, w, t, params), got {f!r}")
        self.f = f
        self.b = as_param("b", b)
        self.params = jax.tree.map(jnp.asarray, params) if params is not None else None
        self.n_disturbances = int(n_disturbances)

    n_inputs = 1
    n_outputs = 1

    @property
    def n_states(self):
        return self.order

    def dynamics(self, t, x, u, w):
        top = self.f(x, w, t, self.params) + self.b * u[0]
        return jnp.concatenate([x[1:], jnp.reshape(top, (1,))])

    def output(self, x):
        return x[:1]


class Nonlinear37(AbstractPlant):
    """The dissertation's nonlinear plant (3.7): ``y'' = a3 y'^3 + a1 y + w + b u``.

    Defaults ``a3 = a1 = b = 1``.  The ``y'^3`` term makes it fragile: for large velocities it
    escapes in finite time, so ``divergence_bound`` is small (|x| > 50 counts as diverged).
    """

    a3: jax.Array
    a1: jax.Array
    b: jax.Array

    n_states = 2
    n_inputs = 1
    n_outputs = 1
    n_disturbances = 1
    divergence_bound = 50.0

    def __init__(self, a3=1.0, a1=1.0, b=1.0):
        self.a3 = as_param("a3", a3)
        self.a1 = as_param("a1", a1)
        self.b = as_param("b", b)

    def dynamics(self, t, x, u, w):
        y, v = x[0], x[1]
        return jnp.stack([v, self.a3 * v**3 + self.a1 * y + w[0] + self.b * u[0]])

    def output(self, x):
        return x[:1]

    def eso_model(self, level: str, b0=1.0):
        """Known model information ``h`` for the ESO (eq. 4.3), as in Figs. 1-2.

        ``"none"`` -> None (ESO1); ``"partial"`` -> ``f_known = a3 y'^3`` (ESO2);
        ``"complete"`` -> ``f_known = a3 y'^3 + a1 y`` (ESO3).  ``h = d f_known / dt`` evaluated on
        the estimates, with ``y'' ~ fhat + b0 u``.
        """
        if level in ("none", None):
            return None
        if level not in ("partial", "complete"):
            raise ValueError(f"model information level must be 'none', 'partial' or 'complete', "
                             f"got {level!r}")
        return Nonlinear37Model(a3=self.a3, a1=self.a1 if level == "complete" else 0.0 * self.a1,
                                b0=as_param("b0", b0, nonzero=True))


class Nonlinear37Model(eqx.Module):
    """``h(xhat, u, t) = 3 a3 xhat_2^2 (xhat_3 + b0 u) + a1 xhat_2``: the time derivative of the
    known part ``a3 y'^3 + a1 y`` of ``f`` on the ESO's estimates."""

    a3: jax.Array
    a1: jax.Array
    b0: jax.Array

    def __call__(self, xhat, u, t):
        v = xhat[1]
        acc = xhat[2] + self.b0 * u
        return 3.0 * self.a3 * v**2 * acc + self.a1 * v

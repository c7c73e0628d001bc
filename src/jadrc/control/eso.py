"""Linear extended state observers (ESO) of any order, continuous and discrete.

The ESO of order ``n`` (an ``(n+1)``-state observer, eq. 4.13) for ``y^(n) = f + b0 u`` is

    xhat_i'     = xhat_(i+1) + l_i (y - xhat_1),                 i < n
    xhat_n'     = xhat_(n+1) + l_n (y - xhat_1) + b0 u
    xhat_(n+1)' = l_(n+1) (y - xhat_1) [+ h(xhat, u, t)]

with state layout ``[yhat, yhat', ..., yhat^(n-1), fhat]``.  The optional known model information
``h`` (eq. 4.3) is the part of ``df/dt`` that is known: the dissertation's ESO2 (partial) and ESO3
(complete model information); without it this is ESO1.

Discretizations (``dt`` given):

* ``"zoh"`` (default): the current (predictor-corrector) observer of Miklosovic, Radke & Gao
  (ACC 2006) on the exact ZOH model: ``xbar_k = Ad xhat_(k-1) + Bd b0 u_(k-1) + Ed h_(k-1)``,
  ``xhat_k = xbar_k + L (y_k - xbar_k,1)``; error poles all at ``exp(-wo dt)``.  The estimate
  used at sample ``k`` already contains ``y_k``.
* ``"euler"``: forward Euler of the continuous ESO with the continuous gains,
  ``xhat_(k+1) = xhat_k + dt (A xhat_k + B b0 u_k + L (y_k - xhat_k,1) + E h_k)``; the estimate
  used at sample ``k`` is ``xhat_k`` (one sample old); error poles at ``1 - wo dt``.

Options:

* ``half_gain=True`` halves the observer gains ``L`` (Herbst et al., IFAC 2020: for the
  bandwidth-parameterized observer the Kalman / Riccati solution is exactly half of ``L``).
* ``fal_delta`` (a number) makes it Han's nonlinear ESO: each innovation ``e = y - xhat_1`` in
  row ``i`` is replaced by ``g_i(e) = delta^(1-alpha_i) fal(e, alpha_i, delta)``
  (:func:`jadrc.control.han.fal_normalized`), equal to ``e`` for ``|e| <= delta``: the ESO is
  the linear
  one for small errors and has the gain reduced as ``|e|^(alpha_i - 1)`` for large ones, which
  limits peaking.  ``fal_alpha`` defaults to (1, 1/2, 1/4, ...) (Han 2009).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import as_param, check_choice, check_dt, check_positive_int
from . import gains as _gains
from .han import default_eso_alpha, fal_normalized

__all__ = ["ESO"]

DISCRETIZATIONS = ("zoh", "euler")


class ESO(eqx.Module):
    """Bandwidth-parameterized linear ESO of plant order ``order`` (``order + 1`` states).

    ``wo`` and ``b0`` are array leaves (traced: new values do not recompile, gradients flow).
    ``model`` is an optional known-model function ``h(xhat, u, t) -> scalar`` added to the
    extended state's derivative (eq. 4.3).
    """

    order: int = eqx.field(static=True)
    wo: jax.Array
    b0: jax.Array
    dt: float | None = eqx.field(static=True)
    discretization: str = eqx.field(static=True)
    model: Callable | None  # a plain function or an eqx.Module (its arrays are leaves)
    half_gain: bool = eqx.field(static=True)
    fal_delta: jax.Array | None
    fal_alpha: tuple | None = eqx.field(static=True)

    def __init__(self, order, wo, b0, dt=None, discretization="zoh", model=None, *,
                 half_gain=False, fal_delta=None, fal_alpha=None):
        self.order = check_positive_int("order", order)
        self.wo = as_param("wo", wo, positive=True)
        self.b0 = as_param("b0", b0, nonzero=True)
        self.dt = check_dt("dt", dt)
        self.discretization = check_choice("discretization", discretization, DISCRETIZATIONS)
        if model is not None and not callable(model):
            raise ValueError(f"model must be a callable h(xhat, u, t) or None, got {model!r}")
        self.model = model
        if not isinstance(half_gain, (bool, np.bool_)):
            raise ValueError(f"half_gain must be True or False, got {half_gain!r}")
        self.half_gain = bool(half_gain)
        self.fal_delta, self.fal_alpha = check_fal("fal", fal_delta, fal_alpha, self.order + 1,
                                                   default_eso_alpha(self.order))

    @property
    def n_states(self) -> int:
        return self.order + 1

    # -- gains --
    def gains(self):
        """Observer gains ``L`` of the active discretization (continuous if ``dt`` is None),
        halved with ``half_gain``."""
        if self.dt is not None and self.discretization == "zoh":
            L = _gains.discrete_observer_gains(self.order, self.wo, self.dt)
        else:
            L = _gains.observer_gains(self.order, self.wo)
        return 0.5 * L if self.half_gain else L

    def continuous_gains(self):
        L = _gains.observer_gains(self.order, self.wo)
        return 0.5 * L if self.half_gain else L

    def innovation(self, e):
        """The per-row innovation vector: ``e`` (linear) or ``g_i(e)`` (nonlinear ESO)."""
        if self.fal_delta is None:
            return e
        delta = self.fal_delta.astype(jnp.result_type(e))
        return jnp.stack([fal_normalized(e, a, delta) for a in self.fal_alpha])

    def _h(self, xhat, u, t):
        if self.model is None:
            return jnp.zeros((), xhat.dtype)
        return jnp.asarray(self.model(xhat, u, t), xhat.dtype).reshape(())

    # -- continuous time --
    def rhs(self, xhat, y, u, t=0.0):
        """Right-hand side ``xhat'`` of the continuous ESO (4.13) with model term (4.3)."""
        n = self.order
        L = self.continuous_gains().astype(xhat.dtype)
        err = self.innovation(y - xhat[0])
        d = jnp.concatenate([xhat[1:], jnp.zeros((1,), xhat.dtype)]) + L * err
        d = d.at[n - 1].add(self.b0 * u)
        return d.at[n].add(self._h(xhat, u, t))

    # -- discrete time --
    def predict(self, xhat, u, t):
        """ZOH predictor ``Ad xhat + Bd b0 u + Ed h(xhat, u, t)`` over one sample."""
        Ad, Bd, Ed = _gains.zoh_extended_model(self.order, self.dt)
        dtype = xhat.dtype
        # Ad is upper triangular with constant entries: unrolled multiply-adds (elementwise ops
        # fuse under vmap; a batched 3x3 dot does not)
        N = self.n_states
        bu = self.b0 * u
        xbar = jnp.stack([sum(float(Ad[i, j]) * xhat[j] for j in range(i, N))
                          + float(Bd[i]) * bu for i in range(N)])
        if self.model is not None:
            xbar = xbar + jnp.asarray(Ed, dtype) * self._h(xhat, u, t)
        return xbar

    def correct(self, xbar, y):
        """Corrector ``xbar + L (y - xbar_1)`` of the current observer."""
        L = self.gains().astype(xbar.dtype)
        return xbar + L * self.innovation(y - xbar[0])

    def euler_update(self, xhat, y, u, t):
        """Forward-Euler update ``xhat + dt * rhs(xhat, y, u, t)``."""
        return xhat + self.dt * self.rhs(xhat, y, u, t)

    def error_matrix(self):
        """Error-dynamics matrix: ``A - L C`` (continuous), ``(I - L C) Ad`` (zoh),
        ``I + dt (A - L C)`` (euler); for the nonlinear ESO, its linearization at zero error."""
        A, _, C, _ = _gains.extended_model(self.order)
        L = self.gains()
        if self.dt is None:
            return jnp.asarray(A) - jnp.outer(L, C)
        if self.discretization == "zoh":
            Ad, _, _ = _gains.zoh_extended_model(self.order, self.dt)
            return (jnp.eye(self.n_states) - jnp.outer(L, C)) @ jnp.asarray(Ad)
        return jnp.eye(self.n_states) + self.dt * (jnp.asarray(A) - jnp.outer(L, C))


def check_fal(name, delta, alpha, size, default):
    """Validate a ``fal`` option: ``(delta leaf or None, alpha tuple or None)``."""
    if delta is None:
        if alpha is not None:
            raise ValueError(f"{name}_alpha needs {name}_delta (the linear-region half-width)")
        return None, None
    delta = as_param(f"{name}_delta", delta, positive=True)
    if alpha is None:
        alpha = default
    try:
        alpha = tuple(float(a) for a in alpha)
    except TypeError:
        raise ValueError(f"{name}_alpha must be a sequence of {size} exponents > 0, "
                         f"got {alpha!r}") from None
    if len(alpha) != size or not all(a > 0 and np.isfinite(a) for a in alpha):
        raise ValueError(f"{name}_alpha must be {size} finite exponents > 0, got {alpha!r}")
    return delta, alpha

"""Process models of the PID-tuning literature: a lag chain with gain, an optional zero, an
optional integrator and a continuous dead time, every number an array leaf."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import as_param, check_dt, is_concrete
from .base import AbstractPlant
from .lti import LTIPlant

__all__ = ["ProcessPlant"]


class ProcessPlant(AbstractPlant):
    """``G(s) = K (1 + tz s) / prod_i (1 + tau_i s) [/ s] * exp(-dead_time s)``.

    The classic process models (FOPDT ``K e^(-theta s) / (1 + tau s)``, SOPDT, lag chains
    ``1/(1+s)^n``, a non-minimum-phase zero ``tz < 0``, integrating processes) with ``K``,
    ``tau`` (one entry per lag), ``tz`` and ``dead_time`` as array leaves: they can be swept,
    varied in robust batches (``tau.1``, ``dead_time``, ...) and differentiated.

    Realization: the lag chain ``x_1' = (q - x_1)/tau_1``, ``x_i' = (x_(i-1) - x_i)/tau_i`` driven
    by ``q = K v`` (or by the integrator ``x_0' = K v`` when ``integrating``), output
    ``y = x_n + tz x_n'`` (strictly proper: a zero needs two lags, or one lag and the
    integrator).  ``v = u_delayed + w``: the load disturbance ``w`` enters at the plant input
    after the dead time (for a loop this is the response to a load before the dead time, shifted
    by ``dead_time``: the same IAE).

    **Dead time** in the sampled loop (``dt``, the controller's sample time): the input is held
    over each sample (ZOH), and the delay line applies ``v_k = sum_j h_j u_(k-j)`` with the
    linear-interpolation weights ``h_j = max(0, 1 - |j - dead_time/dt|)``: exact for a whole
    number of samples, and for a fractional one the mean over the sample of the truly delayed
    input (continuous and piecewise linear in ``dead_time``, so it has a gradient).  The line
    holds ``ceil(max_dead_time / dt)`` past samples (``max_dead_time``, static, defaults to
    ``dead_time``: set it to the largest value a sweep or robust batch will use).  The linear
    analysis (:func:`jadrc.analysis.loop_analysis`) uses exactly this model: ZOH of the rational
    part times ``sum_j h_j z^-j``.
    """

    K: jax.Array
    tau: jax.Array
    tz: jax.Array | None
    dead_time: jax.Array
    integrating: bool = eqx.field(static=True)
    dt: float | None = eqx.field(static=True)
    line: int = eqx.field(static=True)
    max_dead_time: float = eqx.field(static=True)
    n_lags: int = eqx.field(static=True)

    n_inputs = 1
    n_outputs = 1
    n_disturbances = 1

    def __init__(self, K=1.0, tau=(1.0,), tz=0.0, dead_time=0.0, *, integrating=False,
                 dt=None, max_dead_time=None):
        self.K = as_param("K", K, nonzero=True)
        if self.K.ndim:
            raise ValueError(f"K must be a scalar gain, got shape {tuple(self.K.shape)}")
        if isinstance(tau, (int, float)) and not isinstance(tau, bool):
            tau = [tau]
        tau = as_param("tau", tau, positive=True)
        if tau.ndim != 1 or tau.shape[0] < 1:
            raise ValueError("tau must be a list of one or more lag time constants > 0, s "
                             f"(a process with no lag is not a dynamic model), got {tau!r}")
        self.tau = tau
        self.n_lags = int(tau.shape[0])
        if not isinstance(integrating, (bool, np.bool_)):
            raise ValueError(f"integrating must be true or false, got {integrating!r}")
        self.integrating = bool(integrating)
        tz = as_param("tz", tz)
        if self.n_lags + self.integrating < 2:
            if is_concrete(tz) and float(np.asarray(tz)) != 0.0:
                raise ValueError(f"tz={float(np.asarray(tz))}: a zero needs at least two lags "
                                 "(or one lag and integrating = true); with one lag the model "
                                 "would not be strictly proper")
            self.tz = None
        else:
            self.tz = tz
        theta = as_param("dead_time", dead_time, nonnegative=True)
        self.dead_time = theta
        self.dt = check_dt("dt", dt)
        if max_dead_time is None:
            if not is_concrete(theta):
                raise ValueError("a traced dead_time needs max_dead_time (the delay line's "
                                 "length is structure)")
            max_dead_time = float(np.asarray(theta))
        if isinstance(max_dead_time, bool) or not isinstance(max_dead_time, (int, float)) or \
                not (math.isfinite(max_dead_time) and max_dead_time >= 0):
            raise ValueError(f"max_dead_time must be a number of seconds >= 0, got "
                             f"{max_dead_time!r}")
        self.max_dead_time = float(max_dead_time)
        if is_concrete(theta) and float(np.asarray(theta)) > self.max_dead_time * (1 + 1e-6):
            raise ValueError(f"dead_time={float(np.asarray(theta))} exceeds max_dead_time="
                             f"{self.max_dead_time} (the delay line's length)")
        if self.max_dead_time > 0 and self.dt is None:
            raise ValueError("a dead time needs the sample time dt (the delay line runs in the "
                             "sampled loop): pass the controller's dt")
        self.line = 0 if self.max_dead_time == 0 else int(math.ceil(
            self.max_dead_time / self.dt - 1e-9))

    # -- sizes
    @property
    def n_states(self):
        return self.n_lags + int(self.integrating) + self.line

    @property
    def n_dynamic(self):
        """States of the rational part (the lags and the integrator; the delay line follows)."""
        return self.n_lags + int(self.integrating)

    def param_bounds(self) -> dict:
        """``dead_time`` within the delay line (``[0, max_dead_time]`` rounded up to samples)."""
        return {"dead_time": (0.0, self.line * self.dt if self.line else 0.0)}

    def bounds_hint(self, name: str) -> str:
        return " (raise plant.max_dead_time)" if name == "dead_time" else ""

    # -- the rational part
    def _chain(self, x, v):
        tau = self.tau
        dtype = x.dtype
        if self.integrating:
            xi, xl = x[0], x[1:]
            dxi = (self.K * v).astype(dtype)
            q = xi
        else:
            xl = x
            q = self.K * v
        prev = jnp.concatenate([jnp.reshape(q, (1,)).astype(dtype), xl[:-1]])
        dxl = (prev - xl) / tau
        dx = jnp.concatenate([jnp.reshape(dxi, (1,)), dxl]) if self.integrating else dxl
        return dx

    def _out(self, x):
        xl = x[int(self.integrating):]
        y = xl[-1]
        if self.tz is not None:
            prev = xl[-2] if self.n_lags >= 2 else x[0]
            y = y + self.tz * (prev - xl[-1]) / self.tau[-1]
        return y

    def dynamics(self, t, x, u, w):
        nd = self.n_dynamic
        v = jnp.reshape(u, (-1,))[0] + jnp.reshape(w, (-1,))[0]
        dx = self._chain(x[:nd], v)
        return jnp.concatenate([dx, jnp.zeros((self.line,), x.dtype)])

    def output(self, x):
        return jnp.reshape(self._out(x[:self.n_dynamic]), (1,))

    def delay_weights(self, dtype=None):
        """``h_j``, ``j = 0..line``: the delay line's weights (see the class docstring)."""
        dtype = dtype or self.dead_time.dtype
        if not self.line:
            return jnp.ones((1,), dtype)
        s = jnp.clip(jnp.asarray(self.dead_time, dtype) / self.dt, 0.0, float(self.line))
        j = jnp.arange(self.line + 1, dtype=dtype)
        return jnp.maximum(0.0, 1.0 - jnp.abs(j - s))

    def sample_input(self, x, u):
        """Shift the line: ``(x with u_k stored, sum_j h_j u_(k-j))``."""
        if not self.line:
            return x, u
        nd = self.n_dynamic
        u = jnp.reshape(jnp.asarray(u, x.dtype), (1,))
        full = jnp.concatenate([u, x[nd:]])  # u_k, u_(k-1), ..., u_(k-line)
        v = jnp.dot(self.delay_weights(x.dtype), full)
        return jnp.concatenate([x[:nd], full[:-1]]), jnp.reshape(v, (1,))

    def initial_state(self, y0=None):
        dtype = jnp.result_type(float)
        x = jnp.zeros((self.n_states,), dtype)
        if y0 is not None and is_concrete(y0) and np.any(np.asarray(y0) != 0):
            if not self.integrating:
                raise ValueError("a process plant starts at rest with y0 = 0 unless it is "
                                 "integrating: shift the reference instead")
            x = x.at[:self.n_dynamic].set(jnp.asarray(y0, dtype).reshape(()))
        return x

    def lti(self) -> LTIPlant:
        """The rational part as an :class:`~jadrc.plants.LTIPlant` (the chain's realization;
        differentiable in the leaves)."""
        A, B, C = _lti_matrices(self)
        return LTIPlant(A, B, C, B)

    def rational_polynomials(self):
        """``(num, den)`` in ``s`` of the rational part, float64 numpy (host; concrete)."""
        K = float(np.asarray(self.K))
        num = np.array([K])
        if self.tz is not None:
            num = np.polymul(num, [float(np.asarray(self.tz)), 1.0])
        den = np.array([1.0])
        for t in np.asarray(self.tau, dtype=float):
            den = np.polymul(den, [t, 1.0])
        if self.integrating:
            den = np.polymul(den, [1.0, 0.0])
        return num, den


@jax.jit
def _lti_matrices(p):
    """``(A, B, C)`` of the chain's realization, one compiled program per structure (eagerly,
    the vmaps dispatched some dozens of small programs: 0.25 s per call)."""
    nd = p.n_dynamic
    dtype = jnp.result_type(float, p.tau.dtype)
    eye = jnp.eye(nd, dtype=dtype)
    A = jax.vmap(lambda e: p._chain(e, jnp.zeros((), dtype)))(eye).T
    B = p._chain(jnp.zeros((nd,), dtype), jnp.ones((), dtype))[:, None]
    C = jax.vmap(p._out)(eye)[None, :]
    return A, B, C

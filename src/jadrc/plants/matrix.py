"""Transfer matrices of process elements with dead times (multi-loop process control), and the
Ogunnaike-Ray 3 x 3 column."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import check_dt, delay_samples
from .base import AbstractSampledPlant

__all__ = ["ProcessMatrix", "OGUNNAIKE_RAY"]

# Ogunnaike, Lemaire, Morari & Ray (1983), "Advanced multivariable control of a pilot-plant
# distillation column", AIChE J. 29(4), 632-640, as tabulated by Luyben (1986), "Simple method
# for tuning SISO controllers in multivariable systems", Ind. Eng. Chem. Process Des. Dev. 25,
# 654-660: ethanol-water column, time in minutes.  y1 overhead ethanol mole fraction, y2
# side-stream ethanol mole fraction, y3 tray-19 temperature (deg C); u1 reflux flow, u2 side-
# stream draw rate, u3 reboiler steam pressure.  G_33 = 0.87 (11.61 s + 1) e^-s /
# ((3.89 s + 1)(18.8 s + 1)); every other element first order.
OGUNNAIKE_RAY = {
    "K": ((0.66, -0.61, -0.0049), (1.11, -2.36, -0.01), (-34.68, 46.2, 0.87)),
    "tau1": ((6.7, 8.64, 9.06), (3.25, 5.0, 7.09), (8.15, 10.9, 3.89)),
    "tau2": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 18.8)),
    "tz": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 11.61)),
    "dead_time": ((2.6, 3.5, 1.0), (6.5, 3.0, 1.2), (9.2, 9.4, 1.0)),
}


def _matrix(name, value, shape=None):
    arr = jnp.asarray(value, jnp.result_type(float))
    if arr.ndim != 2 or (shape is not None and arr.shape != shape):
        want = f"shape {list(shape)}" if shape is not None else "a matrix (rows of numbers)"
        raise ValueError(f"{name} must be {want}, got shape {list(arr.shape)}")
    return arr


class ProcessMatrix(AbstractSampledPlant):
    """``y_i = sum_j G_ij(s) (u_j + w_j)``, ``G_ij = K_ij (1 + tz_ij s) e^(-theta_ij s) /
    ((1 + tau1_ij s)(1 + tau2_ij s))``: the transfer-matrix models of multi-loop process control.

    Each element is first order (``tau2_ij = 0``) or second order with an optional zero
    (``tau2_ij > 0``; ``tz_ij`` must be 0 on first-order elements), realized like
    :class:`~jadrc.plants.ProcessPlant`'s chain: ``x1' = (K v - x1) / tau1``, ``x2' = (x1 - x2) /
    tau2``, ``y = x2 + tz x2'`` (state: every element's ``x1`` row-major, then the second-order
    elements' ``x2``, then the delay lines).  ``v_ij = u_j(t - theta_ij) + w_j``: the
    disturbances are loads on the inputs, seen by every element of their column after its dead
    time (one disturbance per input).  Dead times are delay lines of whole samples of the loop's
    ``dt`` (required when any is nonzero), one line per input as long as its column's longest
    dead time, shifted once per sample (:meth:`sample_input`): exact under the loop's
    zero-order hold.

    Leaves (sweepable, differentiable): ``K``, ``tau1``, ``tau2``, ``tz`` (n x m) and the scalars
    ``gain_scale`` and ``tau_scale`` (multiply every gain / every time constant).  Structure
    (static): which elements are second order, the dead times.  :data:`OGUNNAIKE_RAY` holds the
    3 x 3 column's model (:meth:`ogunnaike_ray`).
    """

    K: jax.Array
    tau1: jax.Array
    tau2: jax.Array
    tz: jax.Array
    gain_scale: jax.Array
    tau_scale: jax.Array
    second: tuple = eqx.field(static=True)  # per element: second order?
    delay_steps: tuple = eqx.field(static=True)  # per element: dead time in samples
    dead_time: tuple = eqx.field(static=True)  # per element, in the model's time unit
    dt: float | None = eqx.field(static=True)

    divergence_bound = 1e6
    time_unit = "min"

    def __init__(self, K, tau1, tau2=None, tz=None, dead_time=None, *, dt=None, gain_scale=1.0,
                 tau_scale=1.0):
        self.K = _matrix("K", K)
        shape = tuple(self.K.shape)
        self.tau1 = _matrix("tau1", tau1, shape)
        self.tau2 = _matrix("tau2", np.zeros(shape) if tau2 is None else tau2, shape)
        self.tz = _matrix("tz", np.zeros(shape) if tz is None else tz, shape)
        self.gain_scale = jnp.asarray(gain_scale, jnp.result_type(float))
        self.tau_scale = jnp.asarray(tau_scale, jnp.result_type(float))
        t1, t2, z, k = (np.asarray(a, float) for a in (self.tau1, self.tau2, self.tz, self.K))
        if not np.all(np.isfinite(k)) or np.any(k == 0):
            raise ValueError(f"K must be finite and nonzero in every element, got {k.tolist()}")
        if np.any(t1 <= 0) or np.any(t2 < 0):
            raise ValueError("tau1 must be > 0 and tau2 >= 0 (0: a first-order element) in every "
                             f"element, got tau1 {t1.tolist()}, tau2 {t2.tolist()}")
        if np.any((t2 == 0) & (z != 0)):
            raise ValueError("tz must be 0 on first-order elements (tau2 = 0): the element would "
                             "not be strictly proper")
        self.second = tuple(tuple(bool(v > 0) for v in row) for row in t2)
        th = np.zeros(shape) if dead_time is None else np.asarray(dead_time, float)
        if th.shape != shape or np.any(th < 0) or not np.all(np.isfinite(th)):
            raise ValueError(f"dead_time must be a {list(shape)} matrix of values >= 0, got "
                             f"{th.tolist()}")
        self.dead_time = tuple(tuple(float(v) for v in row) for row in th)
        if np.any(th > 0):
            self.dt = check_dt("dt", dt, allow_none=False)
            self.delay_steps = tuple(tuple(delay_samples(f"dead_time[{i + 1}][{j + 1}]", v,
                                                         self.dt) for j, v in enumerate(row))
                                     for i, row in enumerate(th))
        else:
            self.dt = check_dt("dt", dt)
            self.delay_steps = tuple(tuple(0 for _ in row) for row in th)

    @classmethod
    def ogunnaike_ray(cls, dt=None, **kw):
        """The Ogunnaike-Ray column (:data:`OGUNNAIKE_RAY`; dead times need ``dt``, e.g. 0.1)."""
        return cls(**{**OGUNNAIKE_RAY, **kw}, dt=dt)

    # -- sizes
    @property
    def n_outputs(self):
        return len(self.second)

    @property
    def n_inputs(self):
        return len(self.second[0])

    @property
    def n_disturbances(self):
        return self.n_inputs

    @property
    def _line(self):
        """Delay-line length per input (its column's longest dead time, samples)."""
        return tuple(max(row[j] for row in self.delay_steps) for j in range(self.n_inputs))

    @property
    def n_dynamic(self):
        """Element states: every element's first lag (row-major), then the second lags."""
        n, m = self.n_outputs, self.n_inputs
        return n * m + sum(sum(row) for row in self.second)

    @property
    def n_states(self):
        return self.n_dynamic + sum(self._line)

    def elements(self):
        """The effective ``(K, tau1, tau2, tz)`` (n x m each) with the scales applied."""
        return (self.K * self.gain_scale, self.tau1 * self.tau_scale, self.tau2 * self.tau_scale,
                self.tz * self.tau_scale)

    # -- dynamics (vectorized over the elements: one gather per term, no per-element ops)
    @property
    def _second_index(self):
        """Flat (row-major) indices of the second-order elements."""
        return tuple(k for k, sec in enumerate(v for row in self.second for v in row) if sec)

    def _inputs(self, u, w):
        """``v`` (n m,): each element's input (``u`` raw (m,) or per element (n m,))."""
        n, m = self.n_outputs, self.n_inputs
        u = jnp.asarray(u)
        U = u if u.shape[-1] == n * m and n > 1 else jnp.tile(u.reshape(m), n)
        return U + jnp.tile(jnp.reshape(w, (m,)), n)

    def dynamics(self, t, x, u, w):
        K, t1, t2, _ = (a.reshape(-1) for a in self.elements())
        nm, sec = K.shape[0], jnp.asarray(self._second_index, jnp.int32)
        x1 = x[:nm]
        dx1 = (K * self._inputs(u, w) - x1) / t1
        dx2 = (x1[sec] - x[nm:self.n_dynamic]) / t2[sec]
        return jnp.concatenate([dx1.astype(x.dtype), dx2.astype(x.dtype),
                                jnp.zeros((sum(self._line),), x.dtype)])

    def output(self, x):
        _, _, t2, tz = (a.reshape(-1) for a in self.elements())
        nm, sec = t2.shape[0], jnp.asarray(self._second_index, jnp.int32)
        x1 = x[:nm]
        x2 = x[nm:self.n_dynamic]
        y = x1.at[sec].set(x2 + tz[sec] * (x1[sec] - x2) / t2[sec])
        return y.reshape(self.n_outputs, self.n_inputs).sum(axis=1)

    @property
    def _taps(self):
        """Per element, its delayed input's index in ``[line_1, ..., line_m, u]`` (static)."""
        n, m, lines = self.n_outputs, self.n_inputs, self._line
        starts = np.concatenate([[0], np.cumsum(lines)])
        total = int(starts[-1])
        return tuple(total + j if self.delay_steps[i][j] == 0 else
                     int(starts[j]) + lines[j] - self.delay_steps[i][j]
                     for i in range(n) for j in range(m))

    def sample_input(self, x, u):
        """Shift the delay lines; return the per-element delayed inputs (n m,)."""
        m = self.n_inputs
        u = jnp.asarray(u, x.dtype).reshape(m)
        lines = self._line
        if sum(lines) == 0:
            return x, u
        nd = self.n_dynamic
        buf = x[nd:]
        src = jnp.concatenate([buf, u])
        new, off = [], 0
        for j in range(m):  # each line [u_j(k-L), ..., u_j(k-1)] moves on by one
            L = lines[j]
            if L:
                new += [buf[off + 1:off + L], u[j:j + 1]]
            off += L
        return jnp.concatenate([x[:nd], *new]), src[jnp.asarray(self._taps, jnp.int32)]

    def output_derivatives(self, t, x, u, w, order: int):
        if sum(self._line):
            _, u = self.sample_input(x, u)
        return super().output_derivatives(t, x, u, w, order)

    # -- linear models (host, float64)
    def element_polynomials(self, i, j):
        """``(num, den)`` in ``s`` of element ``ij``'s rational part (without the dead time)."""
        K, t1, t2, tz = (np.asarray(a, float)[i, j] for a in self.elements())
        if self.second[i][j]:
            return K * np.array([tz, 1.0]), np.polymul([t1, 1.0], [t2, 1.0])
        return np.array([K]), np.array([t1, 1.0])

    def element_lti(self, i, j):
        """``(A, b, c)`` of element ``ij``'s realization (the simulated chain), float64."""
        K, t1, t2, tz = (np.asarray(a, float)[i, j] for a in self.elements())
        if not self.second[i][j]:
            return np.array([[-1.0 / t1]]), np.array([K / t1]), np.array([1.0])
        A = np.array([[-1.0 / t1, 0.0], [1.0 / t2, -1.0 / t2]])
        return A, np.array([K / t1, 0.0]), np.array([tz / t2, 1.0 - tz / t2])

    def steady_state_gains(self):
        """``G(0)`` (n x m), float64 numpy."""
        return np.asarray(self.elements()[0], float)

    def step_response(self, t):
        """Unit-step responses ``S[k, i, j]`` of ``y_i`` to ``u_j`` at times ``t`` (dead times
        included), float64 numpy: the DMC model."""
        t = np.asarray(t, float)
        n, m = self.n_outputs, self.n_inputs
        K, t1, t2, tz = (np.asarray(a, float) for a in self.elements())
        S = np.zeros((t.size, n, m))
        for i in range(n):
            for j in range(m):
                s = np.maximum(t - self.dead_time[i][j], 0.0)
                if self.second[i][j]:
                    a, b, z = t1[i, j], t2[i, j], tz[i, j]
                    if abs(a - b) < 1e-12 * max(a, b):
                        r = 1 - (1 + s / a - z * s / a ** 2) * np.exp(-s / a)
                    else:
                        r = 1 - ((a - z) * np.exp(-s / a) - (b - z) * np.exp(-s / b)) / (a - b)
                else:
                    r = 1 - np.exp(-s / t1[i, j])
                S[:, i, j] = np.where(t > self.dead_time[i][j], K[i, j] * r, 0.0)
        return S

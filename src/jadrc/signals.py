"""Reference, disturbance and noise signals as pytrees of array leaves.

A :class:`Signal` is a pure function of time ``s(t)``.  Its derivatives
``[s, s', ..., s^(k)]`` (:meth:`Signal.derivatives`) are obtained exactly by forward-mode
autodiff, so smooth profiles feed exact ``r^(i)`` to the ADRC feedforward, and piecewise-constant
signals (steps, pulses) have zero derivatives, as a sampled reference should.  Parameters are
array leaves: a batch of signals is a vmap, and new values never recompile.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._validate import as_param, is_concrete

__all__ = [
    "Signal",
    "Constant",
    "Step",
    "Steps",
    "Ramp",
    "SmoothStep",
    "PulseTrain",
    "Sine",
    "Stack",
    "WhiteNoise",
]


class Signal(eqx.Module):
    """Base class: subclasses implement ``__call__(t)``."""

    def __call__(self, t):  # pragma: no cover - abstract
        raise NotImplementedError

    def derivatives(self, t, order: int):
        """``[s(t), s'(t), ..., s^(order)(t)]`` stacked on the first axis (exact, by jvp)."""
        t = jnp.asarray(t)
        fns = [self.__call__]
        for _ in range(order):
            prev = fns[-1]

            def nxt(tt, prev=prev):
                return jax.jvp(prev, (tt,), (jnp.ones_like(tt),))[1]

            fns.append(nxt)
        return jnp.stack([jnp.asarray(f(t)) for f in fns])

    def __add__(self, other):
        return Sum((self, other))

    def __mul__(self, other):
        return Scaled(self, as_param("scale", other))

    __rmul__ = __mul__


class Sum(Signal):
    terms: tuple

    def __call__(self, t):
        return sum(s(t) for s in self.terms)


class Scaled(Signal):
    signal: Signal
    scale: jax.Array

    def __call__(self, t):
        return self.scale * self.signal(t)


class Constant(Signal):
    """``s(t) = value``."""

    value: jax.Array

    def __init__(self, value=0.0):
        self.value = as_param("value", value)

    def __call__(self, t):
        return self.value + 0.0 * t


class Step(Signal):
    """``initial`` before ``t0``, ``initial + amplitude`` from ``t0`` on."""

    t0: jax.Array
    amplitude: jax.Array
    initial: jax.Array

    def __init__(self, t0=0.0, amplitude=1.0, initial=0.0):
        self.t0 = as_param("t0", t0)
        self.amplitude = as_param("amplitude", amplitude)
        self.initial = as_param("initial", initial)

    def __call__(self, t):
        return self.initial + jnp.where(t >= self.t0, self.amplitude, 0.0 * self.amplitude)


class Steps(Signal):
    """Piecewise constant: ``values[i]`` from ``times[i]`` on, ``initial`` before ``times[0]``."""

    times: jax.Array
    values: jax.Array
    initial: jax.Array

    def __init__(self, times, values, initial=0.0):
        self.times = as_param("times", times).reshape(-1)
        self.values = as_param("values", values).reshape(-1)
        if self.times.shape != self.values.shape:
            raise ValueError(f"times and values must have the same length, got "
                             f"{self.times.shape[0]} and {self.values.shape[0]}")
        self.initial = as_param("initial", initial)

    def __call__(self, t):
        idx = jnp.sum(t >= self.times)
        vals = jnp.concatenate([self.initial.reshape(1), self.values])
        return vals[idx] + 0.0 * t


class Ramp(Signal):
    """``slope * (t - t0)`` after ``t0`` (zero before), plus ``initial``."""

    t0: jax.Array
    slope: jax.Array
    initial: jax.Array

    def __init__(self, t0=0.0, slope=1.0, initial=0.0):
        self.t0 = as_param("t0", t0)
        self.slope = as_param("slope", slope)
        self.initial = as_param("initial", initial)

    def __call__(self, t):
        return self.initial + self.slope * jnp.maximum(t - self.t0, 0.0)


def _smoothstep_coeffs(s: int):
    """Coefficients ``c_j`` of ``S(x) = sum_j c_j x^j`` (degree ``2s+1``), with ``S(0) = 0``,
    ``S(1) = 1`` and the first ``s`` derivatives zero at both ends."""
    coeffs = [0.0] * (2 * s + 2)
    for k in range(s + 1):
        coeffs[s + 1 + k] = (-1) ** k * math.comb(s + k, k) * math.comb(2 * s + 1, s - k)
    return coeffs


class SmoothStep(Signal):
    """A polynomial transition from ``initial`` to ``initial + amplitude`` over
    ``[t0, t0 + duration]`` whose first ``smoothness`` derivatives are continuous (degree
    ``2 smoothness + 1``); use ``smoothness >= n`` for an order-``n`` feedforward."""

    t0: jax.Array
    duration: jax.Array
    amplitude: jax.Array
    initial: jax.Array
    smoothness: int = eqx.field(static=True)

    def __init__(self, t0=0.0, duration=1.0, amplitude=1.0, initial=0.0, smoothness=4):
        self.t0 = as_param("t0", t0)
        self.duration = as_param("duration", duration, positive=True)
        self.amplitude = as_param("amplitude", amplitude)
        self.initial = as_param("initial", initial)
        if not isinstance(smoothness, int) or smoothness < 0:
            raise ValueError(f"smoothness must be an integer >= 0, got {smoothness!r}")
        self.smoothness = smoothness

    def __call__(self, t):
        x = jnp.clip((t - self.t0) / self.duration, 0.0, 1.0)
        s = sum(c * x**j for j, c in enumerate(_smoothstep_coeffs(self.smoothness)) if c != 0)
        return self.initial + self.amplitude * s


class PulseTrain(Signal):
    """Rectangular pulses like Simulink's Pulse Generator: ``amplitude`` during the first
    ``width`` fraction of each ``period`` from ``delay`` on, zero otherwise.  ``bipolar=True``
    alternates the sign from pulse to pulse (+, -, +, ...)."""

    amplitude: jax.Array
    period: jax.Array
    width: jax.Array
    delay: jax.Array
    bipolar: bool = eqx.field(static=True)

    def __init__(self, amplitude=1.0, period=1.0, width=0.5, delay=0.0, bipolar=False):
        self.amplitude = as_param("amplitude", amplitude)
        self.period = as_param("period", period, positive=True)
        self.width = as_param("width", width, positive=True)
        if is_concrete(width) and (np.asarray(width, dtype=float) > 1).any():
            raise ValueError(f"width must be a fraction of the period in (0, 1], got {width!r}")
        self.delay = as_param("delay", delay)
        self.bipolar = bool(bipolar)

    def __call__(self, t):
        tau = t - self.delay
        k = jnp.floor(tau / self.period)
        phase = tau - k * self.period
        on = (tau >= 0) & (phase < self.width * self.period)
        sign = jnp.where(jnp.mod(k, 2) == 1, -1.0, 1.0) if self.bipolar else 1.0
        return jnp.where(on, sign * self.amplitude, 0.0 * self.amplitude)


class Sine(Signal):
    """``offset + amplitude * sin(omega t + phase)`` (omega in rad/s), from ``t0`` on."""

    amplitude: jax.Array
    omega: jax.Array
    phase: jax.Array
    offset: jax.Array
    t0: jax.Array

    def __init__(self, amplitude=1.0, omega=1.0, phase=0.0, offset=0.0, t0=-jnp.inf):
        self.amplitude = as_param("amplitude", amplitude)
        self.omega = as_param("omega", omega)
        self.phase = as_param("phase", phase)
        self.offset = as_param("offset", offset)
        self.t0 = as_param("t0", t0, allow_inf=True)

    def __call__(self, t):
        v = self.amplitude * jnp.sin(self.omega * t + self.phase)
        return self.offset + jnp.where(t >= self.t0, v, 0.0 * v)


class Stack(Signal):
    """A vector signal from scalar ones (one per output or disturbance channel)."""

    signals: tuple

    def __init__(self, signals):
        self.signals = tuple(signals)

    def __call__(self, t):
        return jnp.stack([jnp.asarray(s(t)) for s in self.signals])

    def derivatives(self, t, order: int):
        return jnp.stack([s.derivatives(t, order) for s in self.signals], axis=-1)


class WhiteNoise(eqx.Module):
    """Sampled Gaussian white measurement noise, reproducible from a PRNG key.

    Give either ``std`` (per-sample standard deviation) or ``psd``, a two-sided power spectral
    density in units^2/Hz (units^2 s): band-limited white noise sampled every ``dt`` seconds has
    per-sample variance ``psd / dt`` (Simulink's Band-Limited White Noise convention).  Sample
    ``k`` is drawn from ``fold_in(key, k)``, so values do not depend on how a run is chunked.
    """

    std: jax.Array | None
    psd: jax.Array | None

    def __init__(self, std=None, psd=None):
        if (std is None) == (psd is None):
            raise ValueError("WhiteNoise needs exactly one of std (per-sample standard deviation) "
                             "or psd (two-sided power spectral density)")
        self.std = None if std is None else as_param("std", std)
        self.psd = None if psd is None else as_param("psd", psd)
        for name, v in (("std", std), ("psd", psd)):
            if v is not None and is_concrete(v) and (np.asarray(v, dtype=float) < 0).any():
                raise ValueError(f"noise {name} must be >= 0, got {v!r}")

    def sample_std(self, dt):
        if self.std is not None:
            return self.std
        return jnp.sqrt(self.psd / dt)

    def sample(self, key, k, dt, shape=()):
        # drawn in float32 whatever the precision, so that a float32 and a float64 run of the
        # same key see the same noise (to float32 rounding) and can be compared
        z = jax.random.normal(jax.random.fold_in(key, k), shape, dtype=jnp.float32)
        return self.sample_std(dt) * z.astype(jnp.result_type(float))

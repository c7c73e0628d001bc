"""Closed-loop metrics that accumulate online in the scan carry (memory O(1) in the horizon).

With ``e = r - y`` (the true output, not the measured one) per output and ``u`` per input, sampled
at the controller instants ``t_k`` and weighted by the sample time ``dt`` (rectangle rule):

* ``ise = sum e^2 dt``, ``iae = sum |e| dt``, ``itae = sum t |e| dt``, ``max_abs_error``;
* ``overshoot``: ``max_k (y_k - r_end) sgn(r_end - y_0) / |r_end - y_0|`` clipped at 0, with
  ``r_end`` the reference at the end of the run (a fraction: 0.1 is 10 %);
* ``settling_time``: the last ``t_k`` with ``|y_k - r_end| > band |r_end - y_0|`` (0 if never;
  for a loop whose reference ends where its output started, regulation, the band is absolute:
  ``band`` in output units);
* ``final_error``: ``|e|`` at the last simulated sample (before a divergence);
* ``effort = sum u^2 dt``, ``total_variation = sum |u_k - u_(k-1)|``, ``peak_u = max |u|``,
  ``time_saturated`` (time with ``u`` at a limit), ``u_var`` (sample variance of ``u``, Welford);
* ``u_noise_var`` and ``u_noise_tv`` (with ``simulate(..., noise_twin=True)``): variance and
  total variation of the noise-induced control ``u_noisy - u_clean`` (zero otherwise);
* ``diverged`` and ``t_diverged``: the run left the plant's ``divergence_bound`` or produced a
  non-finite value; from then on the state is frozen and nothing more accumulates.

``window = (t_start, t_end)`` restricts the integral and control measures (not overshoot or
settling) to ``t_start <= t_k < t_end``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

__all__ = ["Metrics"]


class Metrics(eqx.Module):
    ise: jax.Array
    iae: jax.Array
    itae: jax.Array
    max_abs_error: jax.Array
    overshoot: jax.Array
    settling_time: jax.Array
    final_error: jax.Array
    effort: jax.Array
    total_variation: jax.Array
    peak_u: jax.Array
    time_saturated: jax.Array
    u_var: jax.Array
    u_noise_var: jax.Array
    u_noise_tv: jax.Array
    diverged: jax.Array
    t_diverged: jax.Array


class _Running(eqx.Module):
    """Running (Welford) mean / variance and total variation of a signal, weighted per sample."""

    count: jax.Array
    mean: jax.Array
    m2: jax.Array
    tv: jax.Array
    prev: jax.Array


def _running_init(p, dtype, prev=0.0):
    zp = jnp.zeros((p,), dtype)
    return _Running(count=jnp.zeros((), dtype), mean=zp, m2=zp, tv=zp,
                    prev=jnp.broadcast_to(jnp.asarray(prev, dtype), (p,)))


def _running_update(run: _Running, x, wgt, active):
    count = run.count + wgt
    delta = x - run.mean
    mean = run.mean + jnp.where(count > 0, wgt * delta / jnp.maximum(count, 1.0), 0.0)
    return _Running(count=count, mean=mean, m2=run.m2 + wgt * delta * (x - mean),
                    tv=run.tv + wgt * jnp.abs(x - run.prev), prev=jnp.where(active, x, run.prev))


def _variance(run: _Running):
    return run.m2 / jnp.maximum(run.count, 1.0)


def init_noise_acc(p, dtype):
    return _running_init(p, dtype)


def update_noise_acc(acc: _Running, *, du, active, in_window):
    """Variance and total variation of the noise-induced control ``du``."""
    return _running_update(acc, du, (active & in_window).astype(du.dtype), active)


class _Acc(eqx.Module):
    ise: jax.Array
    iae: jax.Array
    itae: jax.Array
    max_abs_error: jax.Array
    peak_dev: jax.Array
    last_out: jax.Array
    last_err: jax.Array
    effort: jax.Array
    peak_u: jax.Array
    time_saturated: jax.Array
    u: _Running


def init_acc(m, p, u0, dtype):
    zm = jnp.zeros((m,), dtype)
    zp = jnp.zeros((p,), dtype)
    return _Acc(ise=zm, iae=zm, itae=zm, max_abs_error=zm, peak_dev=jnp.full((m,), -jnp.inf, dtype),
                last_out=zm, last_err=zm, effort=zp, peak_u=zp, time_saturated=zp,
                u=_running_init(p, dtype, u0))


def update_acc(acc: _Acc, *, t, dt, y, r, u, saturated, active, in_window, r_end, y0, band):
    """One sample.  ``active``: the step is real and not diverged; ``in_window``: inside window."""
    a = active.astype(y.dtype)
    wgt = a * in_window.astype(y.dtype)
    e = r - y
    ae = jnp.abs(e)
    span = r_end - y0
    dev = (y - r_end) * jnp.sign(span)
    # a loop without a setpoint change (regulation) gets an absolute band (in output units)
    outside = jnp.abs(y - r_end) > band * jnp.where(span != 0, jnp.abs(span), 1.0)
    return _Acc(
        ise=acc.ise + wgt * e**2 * dt,
        iae=acc.iae + wgt * ae * dt,
        itae=acc.itae + wgt * t * ae * dt,
        max_abs_error=jnp.maximum(acc.max_abs_error, wgt * ae),
        peak_dev=jnp.where(active, jnp.maximum(acc.peak_dev, dev), acc.peak_dev),
        last_out=jnp.where(active & outside, t, acc.last_out),
        last_err=jnp.where(active, ae, acc.last_err),
        effort=acc.effort + wgt * u**2 * dt,
        peak_u=jnp.maximum(acc.peak_u, wgt * jnp.abs(u)),
        time_saturated=acc.time_saturated + wgt * saturated.astype(y.dtype) * dt,
        u=_running_update(acc.u, u, wgt, active),
    )


def finalize(acc: _Acc, *, r_end, y0, diverged, t_diverged,
             noise_acc: _Running | None = None) -> Metrics:
    span = jnp.abs(r_end - y0)
    safe = jnp.where(span > 0, span, 1.0)
    overshoot = jnp.where(span > 0, jnp.maximum(acc.peak_dev, 0.0) / safe, 0.0)
    return Metrics(
        ise=acc.ise, iae=acc.iae, itae=acc.itae, max_abs_error=acc.max_abs_error,
        overshoot=overshoot, settling_time=acc.last_out, final_error=acc.last_err,
        effort=acc.effort,
        total_variation=acc.u.tv, peak_u=acc.peak_u,
        time_saturated=acc.time_saturated,
        u_var=_variance(acc.u),
        u_noise_var=jnp.zeros_like(acc.u.m2) if noise_acc is None else _variance(noise_acc),
        u_noise_tv=jnp.zeros_like(acc.u.m2) if noise_acc is None else noise_acc.tv,
        diverged=diverged, t_diverged=t_diverged,
    )

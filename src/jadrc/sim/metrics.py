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
  non-finite value; from then on the state is frozen.

**A diverged run never scores better than a healthy one.**  A run within the bound ``B``
(``|y| <= B``) has ``|e| <= |r| + B``, so its tracking integrals are at most those of the error
``|r| + B`` over the whole horizon, ``W = sum (|r| + B)^2 dt`` for ``ise`` (likewise ``iae``,
``itae``).  A diverged run scores ``W`` plus the same integral over the samples after it diverged
(an earlier divergence scores worse); ``max_abs_error = max |r| + B``, ``final_error = |r_end| +
B``, ``settling_time = t_final`` (it never settles), ``overshoot = (|r_end| + B) / |r_end - y_0|``
(0 for regulation, like every run).  These values do not depend on the parameters, so a diverged
run's tracking measures have zero gradient (matching finite differences; the gradient never
carries a NaN from the overflowing step, see :mod:`jadrc._guard`).  The control measures
(``effort``, ``total_variation``, ``peak_u``, ...) are those accumulated before the divergence.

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
    worst: _Worst


class _Worst(eqx.Module):
    """The tracking integrals of the error ``|r| + bound`` (the worst of any run within the
    bound) over the whole horizon (``ise`` ...; the same for every run: unbatched in a vmap over
    plants or controllers) and over the samples after a divergence (``*_after``)."""

    ise: jax.Array
    iae: jax.Array
    itae: jax.Array
    max_abs_error: jax.Array
    ise_after: jax.Array
    iae_after: jax.Array
    itae_after: jax.Array


def init_acc(m, p, u0, dtype):
    zm = jnp.zeros((m,), dtype)
    zp = jnp.zeros((p,), dtype)
    return _Acc(ise=zm, iae=zm, itae=zm, max_abs_error=zm, peak_dev=jnp.full((m,), -jnp.inf, dtype),
                last_out=zm, last_err=zm, effort=zp, peak_u=zp, time_saturated=zp,
                u=_running_init(p, dtype, u0), worst=_Worst(zm, zm, zm, zm, zm, zm, zm))


def _update_worst(w: _Worst, *, t, dt, r, bound, wgt, after):
    ew = jnp.abs(r) + bound
    d_ise, d_iae, d_itae = wgt * ew**2 * dt, wgt * ew * dt, wgt * t * ew * dt
    return _Worst(ise=w.ise + d_ise, iae=w.iae + d_iae, itae=w.itae + d_itae,
                  max_abs_error=jnp.maximum(w.max_abs_error, wgt * ew),
                  ise_after=w.ise_after + after * d_ise, iae_after=w.iae_after + after * d_iae,
                  itae_after=w.itae_after + after * d_itae)


def update_acc(acc: _Acc, *, t, dt, y, r, u, saturated, active, valid, in_window, r_end, y0,
               band, bound):
    """One sample.  ``active``: the step is real and not diverged; ``valid``: the step is real
    (not padding); ``in_window``: inside the window; ``bound``: the divergence bound."""
    a = active.astype(y.dtype)
    wgt = a * in_window.astype(y.dtype)
    worst = _update_worst(acc.worst, t=t, dt=dt, r=r, bound=bound,
                          wgt=(valid & in_window).astype(y.dtype),
                          after=(valid & ~active).astype(y.dtype))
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
        worst=worst,
    )


def finalize(acc: _Acc, *, r_end, y0, diverged, t_diverged, t_final, bound,
             noise_acc: _Running | None = None) -> Metrics:
    span = jnp.abs(r_end - y0)
    safe = jnp.where(span > 0, span, 1.0)
    overshoot = jnp.where(span > 0, jnp.maximum(acc.peak_dev, 0.0) / safe, 0.0)
    w = acc.worst
    bad = jnp.abs(r_end) + bound

    def worse(value, penalty):
        # the measure where healthy, else the penalty (constant in the parameters; the where
        # keeps the diverged branch's sensitivities, which may have overflowed, out)
        return jnp.where(diverged, jax.lax.stop_gradient(penalty), value)

    return Metrics(
        ise=worse(acc.ise, w.ise + w.ise_after),
        iae=worse(acc.iae, w.iae + w.iae_after),
        itae=worse(acc.itae, w.itae + w.itae_after),
        max_abs_error=worse(acc.max_abs_error, w.max_abs_error),
        overshoot=worse(overshoot, jnp.where(span > 0, bad / safe, 0.0)),
        settling_time=worse(acc.last_out, jnp.full_like(acc.last_out, t_final)),
        final_error=worse(acc.last_err, bad),
        effort=acc.effort,
        total_variation=acc.u.tv, peak_u=acc.peak_u,
        time_saturated=acc.time_saturated,
        u_var=_variance(acc.u),
        u_noise_var=jnp.zeros_like(acc.u.m2) if noise_acc is None else _variance(noise_acc),
        u_noise_tv=jnp.zeros_like(acc.u.m2) if noise_acc is None else noise_acc.tv,
        diverged=diverged, t_diverged=t_diverged,
    )

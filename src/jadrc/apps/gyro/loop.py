"""Control and rotation-rate estimation of a vibratory MEMS gyroscope (dissertation ch. 7).

The closed loop of :class:`jadrc.plants.MEMSGyro` under a two-loop :class:`jadrc.DDC` (drive
axis ``x`` and sense axis ``y``, 2nd-order ESOs and control laws (7.6)-(7.10) with the
feedforward ``r''``), the mechanical-thermal and measurement noise of :class:`GyroNoise`, and
the demodulating rate estimator (7.15)-(7.17) of :class:`RateEstimator`, stepped together by
one jitted ``lax.scan`` (:func:`simulate_gyro`).

Per sample ``k`` (``t_k = k dt``):

1. measure ``[x, y + v_k]`` (``v_k`` sense measurement noise);
2. DDC step with ``r_x = A cos(w t)`` (and ``r_x'``, ``r_x''``), ``r_y = 0``: ``u_k = [ud, us]``;
3. rate estimate from the sense ESO's corrected estimate ``[yhat, yhat', fhat]``:
   ``qhat = -(fhat + 2 zeta_y wy yhat' + wy^2 yhat)`` (7.15),
   ``d = -qhat sin(w t + phase) / (A w)``, ``Omega_hat = F(d)`` (7.16) with
   ``F(s) = (1 + lead s) / (tau s + 1)^stages`` (7.17 is ``stages = 2``, ``lead = 0``,
   ``phase = 0``), exactly discretized for ``d`` held over the sample;
4. plant (exactly the LTV model (7.1)) integrated over ``[t_k, t_k + dt]`` by RK4 with ``u_k``
   and the thermal noise forces held.

Noise (§7.5): two-sided PSDs, sampled as band-limited white noise of per-sample variance
``PSD / dt`` held over each sample.  Scaling to simulation units: a force ``F`` (N) is the
acceleration ``F / (m LENGTH_UNIT)`` in units/s^2, so a force PSD ``S_F`` (N^2 s) becomes
``S_F / (m LENGTH_UNIT)^2``; the sense measurement noise is a position noise, so its printed
PSD (1.49e-27, whose unit "N^2 s" cannot describe a position) is read as m^2 s and becomes
``S / LENGTH_UNIT^2`` units^2 s.  ``scale`` multiplies the three PSDs (array leaf).

Online metrics (:class:`GyroMetrics`) need no stored trajectories, so a batch or a gradient
run is memory-bounded; ``checkpoint=True`` rematerializes blocks of ~sqrt(T) samples under
reverse-mode autodiff (memory O(sqrt T)).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..._guard import guard_tree
from ..._rk4 import rk4
from ..._validate import check_dt, check_positive_int
from ...control.ddc import DDC
from ...plants.mems import MASS, MEMSGyro
from ...sim._loop import benign, block_size, freeze, scan_samples, sqrt_block, state_limit, tree_ok
from .estimator import (
    DRIVE_AMPLITUDE,
    DRIVE_FREQUENCY,
    GyroNoise,
    RateEstimator,
)

__all__ = ["GyroNoise", "RateEstimator", "GyroMetrics", "GyroResult", "simulate_gyro",
           "dissertation_controller", "DRIVE_AMPLITUDE", "DRIVE_FREQUENCY", "measure_psd"]

GROUP = 10  # samples per innermost scan (short inner loops run faster on CPU here)


def dissertation_controller(dt=1e-7, *, wc=(4.95e5, 5e5), wo=(2.45e6, 2e7), b0=None,
                            u_limit=100.0, discretization="zoh"):
    """The DDC of §7.5: drive ``(wc, wo) = (4.95e5, 2.45e6)``, sense ``(5e5, 2e7)`` rad/s,
    ``b0 = K / m = 4.169e8`` on both loops, 2nd order, sampled every ``dt`` (ZOH ESOs: exact
    discretizations, stable for any ``wo dt``), both controls clipped to ``+-u_limit`` (Fig. 18's
    +-100; with it the drive amplitude builds up in about 1 ms as in Fig. 15; None: no limit)."""
    if b0 is None:
        b0 = 0.8338 / MASS
    lim = jnp.inf if u_limit is None else float(u_limit)
    return DDC((2, 2), b0, list(wc), list(wo), dt=dt, discretization=discretization,
               u_min=-lim, u_max=lim)


class GyroMetrics(eqx.Module):
    """Online metrics of one run (scalars; see :func:`simulate_gyro` for the windows).

    * ``drive_amp_err``: max ``|sqrt(x^2 + (x'/w)^2) - A|`` for ``t >= t_drive`` (units);
    * ``drive_track_err``: max ``|x - r_x|`` for ``t >= t_drive``;
    * ``sense_peak``, ``sense_rms``: max and RMS ``|y|`` for ``t >= t_drive`` (true output);
    * ``rate_peak_err``, ``rate_rms_err``: max and RMS ``|Omega_hat - Omega|`` for ``t >= t_rate``;
    * ``rate_amp``, ``rate_lag``, ``rate_offset``: least-squares fit of ``Omega_hat`` on
      ``[sin, cos, 1]`` at ``f_rate`` for ``t >= t_rate``: amplitude, phase lag (rad, positive
      = estimate lags) and offset;
    * ``u_peak``: max ``|u|`` per input over the whole run; ``u_peak_after``: for ``t >= t_drive``;
    * ``diverged``: the state left the plant's divergence bound ``B`` (the run is frozen from then
      on); every error metric above of a diverged run is ``B`` (worse than any healthy run's,
      finite, with zero gradient).
    """

    drive_amp_err: jax.Array
    drive_track_err: jax.Array
    sense_peak: jax.Array
    sense_rms: jax.Array
    rate_peak_err: jax.Array
    rate_rms_err: jax.Array
    rate_amp: jax.Array
    rate_lag: jax.Array
    rate_offset: jax.Array
    u_peak: jax.Array
    u_peak_after: jax.Array
    diverged: jax.Array


class GyroResult(eqx.Module):
    """Decimated trajectories (``None`` with ``save=False``) and the metrics.

    ``t`` (T,), ``x`` (T, 4) plant state ``[x, x', y, y']``, ``y_meas`` (T, 2), ``rx`` (T,),
    ``u`` (T, 2) ``[ud, us]``, ``omega`` / ``omega_hat`` (T,), ``q`` / ``qhat`` (T,) the true
    and estimated Coriolis + quadrature signal (7.12), ``xhat`` (T, 6) both ESOs' estimates.
    """

    t: jax.Array | None
    x: jax.Array | None
    y_meas: jax.Array | None
    rx: jax.Array | None
    u: jax.Array | None
    omega: jax.Array | None
    omega_hat: jax.Array | None
    q: jax.Array | None
    qhat: jax.Array | None
    xhat: jax.Array | None
    metrics: GyroMetrics


def simulate_gyro(plant: MEMSGyro, controller: DDC, estimator: RateEstimator | None = None, *,
                  t_final=0.1, noise: GyroNoise | None = None, key=None, save_every=None,
                  checkpoint=False, t_drive=1e-3, t_rate=2.5e-3, sense_open=False,
                  amplitude=DRIVE_AMPLITUDE, omega=DRIVE_FREQUENCY, unroll=1):
    """Simulate the gyroscope loop over ``[0, t_final)`` at the controller's sample time.

    ``save_every``: keep every k-th sample of the trajectories (None: metrics only, O(1)
    memory).  ``sense_open=True`` applies ``us = 0`` (the uncontrolled sense axis, the reference
    of the sense residual).  ``amplitude``, ``omega``: the drive reference ``A cos(w t)``.
    ``t_drive``, ``t_rate``: start of the drive / sense and of the rate metrics windows.
    ``unroll``: scan unrolling (4 runs ~10 % faster but compiles twice as long).  The number of
    samples (``t_final / dt``), ``save_every`` and the structure of the pytrees are static (a
    new value compiles); every numeric parameter is a traced leaf.  Works under ``jit``,
    ``vmap`` (over plant, controller, estimator, noise pytrees) and ``grad``.
    """
    if not isinstance(controller, DDC) or controller.orders != (2, 2):
        raise ValueError("controller must be a 2-loop jadrc.DDC of orders (2, 2) (drive, sense), "
                         "e.g. jadrc.apps.gyro.dissertation_controller()")
    if controller.dt is None:
        raise ValueError("the gyroscope loop needs a discrete controller (dt set)")
    dt = controller.dt
    t_final = check_dt("t_final", t_final, allow_none=False)
    steps = int(round(t_final / dt))
    if steps < 2:
        raise ValueError(f"t_final={t_final} is shorter than two samples (dt={dt})")
    if save_every is not None:
        save_every = check_positive_int("save_every", save_every)
    if noise is not None and not isinstance(noise, GyroNoise):
        raise ValueError(f"noise must be a jadrc.apps.gyro.GyroNoise or None, got {noise!r}")
    if estimator is None:
        estimator = RateEstimator()
    if key is None:
        key = jax.random.PRNGKey(0)
    return _simulate_gyro(plant, controller, estimator, noise, key,
                          jnp.asarray(t_drive, jnp.result_type(float)),
                          jnp.asarray(t_rate, jnp.result_type(float)),
                          jnp.asarray(amplitude, jnp.result_type(float)),
                          jnp.asarray(omega, jnp.result_type(float)),
                          dt=float(dt), steps=steps, save_every=save_every,
                          checkpoint=bool(checkpoint), sense_open=bool(sense_open),
                          unroll=int(unroll))


@eqx.filter_jit
def _simulate_gyro(plant, controller, est, noise, key, t_drive, t_rate, A, w, *, dt, steps,
                   save_every, checkpoint, sense_open, unroll):
    dtype = jnp.result_type(float)
    Ad, Bd = est.discretize(dt)
    bound = plant.divergence_bound
    big = state_limit(dtype)
    two_pi_f = 2 * jnp.pi * plant.f_rate

    x0 = plant.initial_state()
    cs0 = controller.init(jnp.zeros((2,), dtype),
                          r0=jnp.stack([jnp.stack([A, 0.0 * A, -A * w**2]), jnp.zeros(3, dtype)]))
    z0 = jnp.zeros((est.n_states,), dtype)
    zero = jnp.zeros((), dtype)
    acc0 = dict(amp=zero, track=zero, ypk=zero, ysq=zero, ny=zero, epk=zero, esq=zero,
                ne=zero, G=jnp.zeros((3, 3), dtype), h=jnp.zeros((3,), dtype),
                upk=jnp.zeros((2,), dtype), upk2=jnp.zeros((2,), dtype))
    carry0 = (x0, cs0, z0, acc0, jnp.array(False))

    guarded = (plant, controller, est, A, w, Ad, Bd)

    def step(carry, inp):
        # every input passes the gradient guard (as in jadrc.sim.closed_loop): a derivative
        # leaving a step is finite even where a diverging step overflowed
        return _step(*guard_tree(guarded), guard_tree(carry), guard_tree(inp))

    def _step(plant, controller, est, A, w, Ad, Bd, carry, inp):
        k, wv = inp
        x_real, cs_real, z_real, acc, div = carry
        t = k.astype(dtype) * dt
        valid = k < steps
        # a frozen (or padding) step computes from the initial state, whose values are benign
        # (double-where): its discarded results stay finite
        live = valid & ~div
        x, cs, z = benign(live, x_real, x0), benign(live, cs_real, cs0), benign(live, z_real, z0)
        c, s = jnp.cos(w * t), jnp.sin(w * t)
        r = jnp.stack([jnp.stack([A * c, -A * w * s, -A * w**2 * c]), jnp.zeros(3, dtype)])
        if noise is not None:
            wk, vk = wv
        else:
            wk, vk = jnp.zeros((2,), dtype), zero
        y_meas = jnp.stack([x[0], x[2] + vk])
        u, cs_new = controller.sim_step(cs, y_meas, r)
        if sense_open:
            u = u.at[1].set(0.0)
        xh_s = controller.loop(1).estimate(cs_new[1])
        qh = est.qhat(xh_s)
        d = est.demodulate(t, qh)
        om_hat = est.output(z, d)
        z_new = jnp.sum(Ad * z, axis=1) + Bd * d  # (a tiny dot is slower on CPU)
        x_new = rk4(lambda tt, xx: plant.dynamics(tt, xx, u, wk), x, t, dt)
        ok = tree_ok(x_new, bound) & tree_ok((u, z_new))
        active = valid & ~div
        newly = active & ~ok
        x_next = freeze(active, x_new, x_real, bound)
        cs_next = freeze(active, cs_new, cs_real, big)
        z_next = freeze(active, z_new, z_real, big)
        om = plant.rate(t)
        err = om_hat - om
        in_d = active & (t >= t_drive)
        in_r = active & (t >= t_rate)
        amp = jnp.sqrt(x[0] ** 2 + (x[1] / w) ** 2)
        ph = jnp.stack([jnp.sin(two_pi_f * t), jnp.cos(two_pi_f * t), jnp.ones((), dtype)])

        def mx(old, new, on):
            return jnp.where(on, jnp.maximum(old, new), old)

        acc = dict(
            amp=mx(acc["amp"], jnp.abs(amp - A), in_d),
            track=mx(acc["track"], jnp.abs(x[0] - A * c), in_d),
            ypk=mx(acc["ypk"], jnp.abs(x[2]), in_d),
            ysq=acc["ysq"] + jnp.where(in_d, x[2] ** 2, zero),
            ny=acc["ny"] + jnp.where(in_d, 1.0, zero),
            epk=mx(acc["epk"], jnp.abs(err), in_r),
            esq=acc["esq"] + jnp.where(in_r, err**2, zero),
            ne=acc["ne"] + jnp.where(in_r, 1.0, zero),
            G=acc["G"] + jnp.where(in_r, jnp.outer(ph, ph), zero),
            h=acc["h"] + jnp.where(in_r, ph * om_hat, zero),
            upk=mx(acc["upk"], jnp.abs(u), active),
            upk2=mx(acc["upk2"], jnp.abs(u), in_d),
        )
        out = None
        if save_every is not None:
            xh = jnp.concatenate([controller.loop(0).estimate(cs_new[0]), xh_s])
            out = dict(t=t, x=x, y_meas=y_meas, rx=A * c, u=u, omega=om, omega_hat=om_hat,
                       q=plant.coriolis_quadrature(t, x), qhat=qh, xhat=xh)
        return (x_next, cs_next, z_next, acc, div | newly), out

    # blocks of samples: the noise of a block is drawn at once, vectorized over its sample
    # indices (sample k still comes from fold_in(key, k)); saved outputs are every save_every-th
    # sample of a block; under checkpoint a block of ~sqrt(T) samples is rematerialized
    g = save_every if save_every is not None else GROUP
    block = block_size(steps, g, sqrt_block(steps) if checkpoint
                       else 10000 if save_every is None else 2000)
    def noise_of(kb):  # a block's noise at once, vectorized (sample k from fold_in(key, k))
        return None if noise is None else jax.vmap(lambda k: noise.sample(key, k, dt))(kb)

    (xT, csT, zT, acc, div), outs = scan_samples(step, carry0, steps, block=block, group=g,
                                                 checkpoint=checkpoint, block_inputs=noise_of,
                                                 unroll=unroll)

    G = acc["G"] + 1e-30 * jnp.eye(3, dtype=dtype)
    coef = jnp.linalg.solve(G, acc["h"])
    ne = jnp.maximum(acc["ne"], 1.0)
    worst = jnp.asarray(bound, dtype)  # a diverged run's errors: worse than any healthy run's

    def err(v):
        return jnp.where(div, worst, v)

    metrics = GyroMetrics(
        drive_amp_err=err(acc["amp"]), drive_track_err=err(acc["track"]),
        sense_peak=err(acc["ypk"]),
        sense_rms=err(jnp.sqrt(acc["ysq"] / jnp.maximum(acc["ny"], 1.0))),
        rate_peak_err=err(acc["epk"]), rate_rms_err=err(jnp.sqrt(acc["esq"] / ne)),
        rate_amp=jnp.hypot(coef[0], coef[1]), rate_lag=jnp.arctan2(-coef[1], coef[0]),
        rate_offset=coef[2], u_peak=acc["upk"], u_peak_after=acc["upk2"], diverged=div)
    if outs is None:
        return GyroResult(None, None, None, None, None, None, None, None, None, None, metrics)
    return GyroResult(t=outs["t"], x=outs["x"], y_meas=outs["y_meas"], rx=outs["rx"],
                      u=outs["u"], omega=outs["omega"], omega_hat=outs["omega_hat"],
                      q=outs["q"], qhat=outs["qhat"], xhat=outs["xhat"], metrics=metrics)


def measure_psd(samples, dt):
    """Two-sided PSD estimate of white samples: ``var * dt`` (the inverse of ``PSD / dt``)."""
    samples = jnp.asarray(samples)
    return jnp.var(samples, axis=0) * dt

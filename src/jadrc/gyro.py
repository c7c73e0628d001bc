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

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from ._validate import as_param, check_choice, check_dt, check_positive_int
from .ddc import DDC
from .plants.mems import LENGTH_UNIT, MASS, MEMSGyro
from .simulate import _rk4_tree

__all__ = ["GyroNoise", "RateEstimator", "GyroMetrics", "GyroResult", "simulate_gyro",
           "dissertation_controller", "DRIVE_AMPLITUDE", "DRIVE_FREQUENCY", "measure_psd"]

#: drive reference amplitude (simulation units; 1 um) and angular frequency (rad/s), §7.5
DRIVE_AMPLITUDE = 50.0
DRIVE_FREQUENCY = 84194.7
NOISE_UNITS = ("physical", "literal")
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


class GyroNoise(eqx.Module):
    """Mechanical-thermal force noise on both axes and position noise on the sense output.

    ``psd_drive``, ``psd_sense``: two-sided PSDs of the thermal forces (§7.5: 2.4e-28 and
    1.63e-27 N^2 s; the sense value is ``4 k T c`` of the sense damping at 300 K, so it is
    physical); ``psd_meas``: the sense position-measurement noise (§7.5: 1.49e-27); ``scale``
    multiplies all three.  ``units`` says how they enter the simulation-unit model:

    * ``"physical"``: forces in N^2 s become accelerations ``S_F / (m LENGTH_UNIT)^2``
      (units^2/s^3), and the measurement PSD, a position noise whose printed unit "N^2 s"
      cannot be right, is read as m^2 s and becomes ``S / LENGTH_UNIT^2`` (units^2 s);
    * ``"literal"``: the printed numbers are used as they are, as PSDs of the simulation-unit
      accelerations and position (what band-limited white-noise blocks of that "noise power"
      do in a simulation-unit model).  This makes all three negligible.

    ``accel_psd()`` and ``meas_psd()`` give the PSDs in simulation units; :meth:`sample` draws
    sample ``k`` from ``fold_in(key, k)`` (the same key gives the same noise however a run is
    chunked), with per-sample variance ``PSD / dt``.
    """

    psd_drive: jax.Array
    psd_sense: jax.Array
    psd_meas: jax.Array
    scale: jax.Array
    units: str = eqx.field(static=True)

    def __init__(self, psd_drive=2.4e-28, psd_sense=1.63e-27, psd_meas=1.49e-27, scale=1.0,
                 units="physical"):
        self.units = check_choice("units", units, NOISE_UNITS)
        self.psd_drive = as_param("psd_drive", psd_drive, nonnegative=True)
        self.psd_sense = as_param("psd_sense", psd_sense, nonnegative=True)
        self.psd_meas = as_param("psd_meas", psd_meas, nonnegative=True)
        self.scale = as_param("scale", scale, nonnegative=True)

    def accel_psd(self):
        """``[S_wx, S_wy]``: the thermal accelerations' PSDs in units^2/s^3."""
        c = (MASS * LENGTH_UNIT) ** -2 if self.units == "physical" else 1.0
        return self.scale * c * jnp.stack([self.psd_drive, self.psd_sense])

    def meas_psd(self):
        """The sense measurement noise PSD in units^2 s."""
        c = LENGTH_UNIT**-2 if self.units == "physical" else 1.0
        return self.scale * self.psd_meas * c

    def sample(self, key, k, dt):
        """``(w, v)``: thermal accelerations (2,) and the sense measurement noise of sample k."""
        z = jax.random.normal(jax.random.fold_in(key, k), (3,))
        w = jnp.sqrt(self.accel_psd() / dt) * z[:2]
        v = jnp.sqrt(self.meas_psd() / dt) * z[2]
        return w.astype(jnp.result_type(float)), v.astype(jnp.result_type(float))


class RateEstimator(eqx.Module):
    """Demodulation of the ESO's Coriolis estimate (7.15)-(7.17), with optional extensions.

    ``Omega_hat = F(-qhat sin(w t + phase) / (A w))`` with
    ``F(s) = N(s) (1 + lead s) / (tau s + 1)^stages``.  ``N(s)`` is 1, or with
    ``notch=True`` the notch ``(s^2 + (2w)^2) / (s^2 + notch_width s + (2w)^2)`` at twice the
    drive frequency, where demodulation puts the quadrature term and the rate's own image
    (7.13): it removes them without the LPF's lag, so ``tau`` can be small.  The dissertation's
    estimator is ``tau = 6.7e-5``, ``stages = 2``, ``lead = 0``, ``phase = 0``, no notch.
    ``zeta_y`` and ``wy`` are the *model* values used in (7.15) (nominal, also when the plant is
    perturbed).  ``tau``, ``lead`` (s), ``phase`` (rad), ``notch_width`` (rad/s) are array
    leaves (tunable); ``stages`` and ``notch`` are static.  The filter is discretized exactly
    for its input held over each sample.
    """

    tau: jax.Array
    lead: jax.Array
    phase: jax.Array
    notch_width: jax.Array
    amplitude: jax.Array
    omega: jax.Array
    zeta_y: jax.Array
    wy: jax.Array
    stages: int = eqx.field(static=True)
    notch: bool = eqx.field(static=True)

    def __init__(self, tau=6.7e-5, stages=2, lead=0.0, phase=0.0, notch=False,
                 notch_width=2e4, amplitude=DRIVE_AMPLITUDE, omega=DRIVE_FREQUENCY,
                 zeta_y=3.125e-4, wy=80864.6):
        self.tau = as_param("tau", tau, positive=True)
        self.lead = as_param("lead", lead)
        self.phase = as_param("phase", phase)
        self.notch_width = as_param("notch_width", notch_width, positive=True)
        self.amplitude = as_param("amplitude", amplitude, positive=True)
        self.omega = as_param("omega", omega, positive=True)
        self.zeta_y = as_param("zeta_y", zeta_y)
        self.wy = as_param("wy", wy, positive=True)
        self.stages = check_positive_int("stages", stages)
        if not isinstance(notch, bool):
            raise ValueError(f"notch must be True or False, got {notch!r}")
        self.notch = notch

    @property
    def n_states(self):
        return self.stages + (2 if self.notch else 0)

    def qhat(self, xhat_sense):
        """(7.15) from the sense ESO's ``[yhat, yhat', fhat]``."""
        return -(xhat_sense[2] + 2 * self.zeta_y * self.wy * xhat_sense[1]
                 + self.wy**2 * xhat_sense[0])

    def demodulate(self, t, qhat):
        return -qhat * jnp.sin(self.omega * t + self.phase) / (self.amplitude * self.omega)

    def _continuous(self):
        """``(A, B)`` of the filter state ``[notch x1, x2 (if any), z_1..z_N]`` driven by d."""
        N, K = self.stages, self.n_states
        dtype = jnp.result_type(float)
        a = 1.0 / self.tau
        A = jnp.zeros((K, K), dtype)
        B = jnp.zeros((K,), dtype)
        o = 0
        if self.notch:
            # x2 = b s / (s^2 + b s + w^2) d (balanced, scaled by b: every entry of A dt is
            # small, so the matrix exponential is accurate in float32); notch output d - x2
            w = 2 * self.omega
            b = self.notch_width
            A = A.at[0, 1].set(w).at[1, 0].set(-w).at[1, 1].set(-b)
            B = B.at[1].set(b)
            o = 2
            A = A.at[o, 1].set(-a)  # z_1' = a (d - x2 - z_1)
        idx = o + jnp.arange(N)
        A = A.at[idx, idx].set(-a)
        A = A.at[idx[1:], idx[:-1]].set(a)
        B = B.at[o].set(a)
        return A, B

    def discretize(self, dt):
        """``(Ad, Bd)``: the exact discretization of the filter for ``d`` held over ``dt``."""
        A, B = self._continuous()
        K = self.n_states
        M = jnp.zeros((K + 1, K + 1), A.dtype).at[:K, :K].set(A).at[:K, K].set(B)
        E = jax.scipy.linalg.expm(M * dt)
        return E[:K, :K], E[:K, K]

    def output(self, z, d):
        """``Omega_hat = z_N + lead z_N'`` (``z_0`` the notch output or ``d``)."""
        zl = z[2:] if self.notch else z
        if self.stages > 1:
            prev = zl[-2]
        elif self.notch:
            prev = d - z[1]
        else:
            prev = d
        return zl[-1] + self.lead * (prev - zl[-1]) / self.tau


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
    * ``diverged``: the state left the plant's divergence bound (the run is frozen from then on).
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
                         "e.g. jadrc.gyro.dissertation_controller()")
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
        raise ValueError(f"noise must be a jadrc.gyro.GyroNoise or None, got {noise!r}")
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
    sense = controller.loop(1)
    bound = plant.divergence_bound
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

    def step(carry, inp):
        k, wv = inp
        x, cs, z, acc, div = carry
        t = k.astype(dtype) * dt
        valid = k < steps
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
        xh_s = sense.estimate(cs_new[1])
        qh = est.qhat(xh_s)
        d = est.demodulate(t, qh)
        om_hat = est.output(z, d)
        z_new = jnp.sum(Ad * z, axis=1) + Bd * d  # (a tiny dot is slower on CPU)
        x_new = _rk4_tree(lambda tt, xx: plant.dynamics(tt, xx, u, wk), x, t, dt)
        ok = (jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.abs(x_new) < bound)
              & jnp.all(jnp.isfinite(u)) & jnp.all(jnp.isfinite(z_new)))
        active = valid & ~div
        newly = active & ~ok
        keep = active & ok

        def sel(a, b):
            return jnp.where(keep, a, b)

        x_next = sel(x_new, x)
        cs_next = jax.tree.map(sel, cs_new, cs)
        z_next = sel(z_new, z)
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
    if checkpoint:
        block = max(1, int(math.ceil(math.sqrt(steps))))
    else:
        block = min(steps, 10000 if save_every is None else 2000)
    block = (save_every or GROUP) * max(1, -(-block // (save_every or GROUP)))
    n_blocks = -(-steps // block)
    ks = jnp.arange(n_blocks * block).reshape((n_blocks, block))

    def run_block(carry, kb):
        wv = None
        if noise is not None:
            wv = jax.vmap(lambda k: noise.sample(key, k, dt))(kb)
        g = save_every if save_every is not None else GROUP

        def group(c, inp):  # g samples; with save_every, the first one's outputs kept
            c, o = jax.lax.scan(step, c, inp, unroll=unroll)
            return c, None if o is None else jax.tree.map(lambda a: a[0], o)

        split = jax.tree.map(lambda a: a.reshape((-1, g) + a.shape[1:]), (kb, wv))
        return jax.lax.scan(group, carry, split)

    if checkpoint:
        run_block = jax.checkpoint(run_block)
    (xT, csT, zT, acc, div), outs = jax.lax.scan(run_block, carry0, ks)

    G = acc["G"] + 1e-30 * jnp.eye(3, dtype=dtype)
    coef = jnp.linalg.solve(G, acc["h"])
    ne = jnp.maximum(acc["ne"], 1.0)
    metrics = GyroMetrics(
        drive_amp_err=acc["amp"], drive_track_err=acc["track"], sense_peak=acc["ypk"],
        sense_rms=jnp.sqrt(acc["ysq"] / jnp.maximum(acc["ny"], 1.0)),
        rate_peak_err=acc["epk"], rate_rms_err=jnp.sqrt(acc["esq"] / ne),
        rate_amp=jnp.hypot(coef[0], coef[1]), rate_lag=jnp.arctan2(-coef[1], coef[0]),
        rate_offset=coef[2], u_peak=acc["upk"], u_peak_after=acc["upk2"], diverged=div)
    if outs is None:
        return GyroResult(None, None, None, None, None, None, None, None, None, None, metrics)
    n_save = -(-steps // save_every)
    outs = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[:n_save], outs)
    return GyroResult(t=outs["t"], x=outs["x"], y_meas=outs["y_meas"], rx=outs["rx"],
                      u=outs["u"], omega=outs["omega"], omega_hat=outs["omega_hat"],
                      q=outs["q"], qhat=outs["qhat"], xhat=outs["xhat"], metrics=metrics)


def measure_psd(samples, dt):
    """Two-sided PSD estimate of white samples: ``var * dt`` (the inverse of ``PSD / dt``)."""
    samples = jnp.asarray(samples)
    return jnp.var(samples, axis=0) * dt

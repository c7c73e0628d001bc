"""The gyroscope's noise model and the demodulating rate estimator (dissertation 7.5, 7.15-7.17);
see :mod:`jadrc.apps.gyro.loop` for the loop that steps them."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..._validate import as_param, check_choice, check_positive_int
from ...control._linear import zoh
from ...plants.mems import LENGTH_UNIT, MASS

__all__ = ["GyroNoise", "RateEstimator", "DRIVE_AMPLITUDE", "DRIVE_FREQUENCY", "NOISE_UNITS"]

#: drive reference amplitude (simulation units; 1 um) and angular frequency (rad/s), §7.5
DRIVE_AMPLITUDE = 50.0
DRIVE_FREQUENCY = 84194.7
NOISE_UNITS = ("physical", "literal")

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
        return zoh(A, B, dt)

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

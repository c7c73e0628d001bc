"""The one fixed-step RK4 of the package (plants, continuous controllers, the gyro loop)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def rk4(fn, z, t, h, times=None):
    """One classical RK4 step of ``z' = fn(t, z)`` from ``t`` over ``h``; ``z`` any pytree.

    ``times``: the stage times ``(t_mid, t_end)`` where the caller computes them exactly
    (:func:`stage_times`); by default ``t + h / 2`` and ``t + h``."""

    def axpy(a, x, y):
        return jax.tree.map(lambda xi, yi: xi + a * yi, x, y)

    t_mid, t_end = (t + 0.5 * h, t + h) if times is None else times
    k1 = fn(t, z)
    k2 = fn(t_mid, axpy(0.5 * h, z, k1))
    k3 = fn(t_mid, axpy(0.5 * h, z, k2))
    k4 = fn(t_end, axpy(h, z, k3))
    return jax.tree.map(lambda zi, a, b, c, d: zi + (h / 6.0) * (a + 2 * b + 2 * c + d),
                        z, k1, k2, k3, k4)


def stage_times(k, i, substeps, dt, dtype):
    """``(t_start, t_mid, t_end)`` of RK4 substep ``i`` of sample ``k`` (``h = dt / substeps``),
    each one rounding of an exact multiple of ``h / 2``: the same value however the compiler
    fuses the arithmetic (``t + h`` rounds twice and may be contracted into a fused multiply-add
    or not, which moved a signal's edge on the sample grid by a whole stage).  The first
    substep starts at the sample time ``k * dt`` and the last ends at ``(k + 1) * dt``: the
    sample times of the loop, so that an edge at a sample instant is seen the same way by the
    RK4 stage that ends there and by the sample that starts there."""
    h = dt / substeps
    kf = jnp.asarray(k).astype(dtype)
    n = kf * substeps + i  # exact: an integer below 2 ** 24 (float32) or 2 ** 53
    t_mid = (n + 0.5) * h
    if isinstance(i, int):  # an unrolled substep: chosen at trace time
        t_start = kf * dt if i == 0 else n * h
        t_end = (kf + 1) * dt if i == substeps - 1 else (n + 1) * h
    else:  # a fori_loop's index
        t_start = jnp.where(i == 0, kf * dt, n * h)
        t_end = jnp.where(i == substeps - 1, (kf + 1) * dt, (n + 1) * h)
    return t_start, t_mid, t_end

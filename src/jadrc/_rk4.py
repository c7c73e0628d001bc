"""The one fixed-step RK4 of the package (plants, continuous controllers, the gyro loop)."""

from __future__ import annotations

import jax


def rk4(fn, z, t, h):
    """One classical RK4 step of ``z' = fn(t, z)`` from ``t`` over ``h``; ``z`` any pytree."""

    def axpy(a, x, y):
        return jax.tree.map(lambda xi, yi: xi + a * yi, x, y)

    k1 = fn(t, z)
    k2 = fn(t + 0.5 * h, axpy(0.5 * h, z, k1))
    k3 = fn(t + 0.5 * h, axpy(0.5 * h, z, k2))
    k4 = fn(t + h, axpy(h, z, k3))
    return jax.tree.map(lambda zi, a, b, c, d: zi + (h / 6.0) * (a + 2 * b + 2 * c + d),
                        z, k1, k2, k3, k4)

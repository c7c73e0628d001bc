"""Random variations: one transformation of standard draws into ``{dist, low, high | mean,
std}`` distributions, shared by robust tuning (jax PRNG) and sweeps (numpy streams)."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np


def transform(d: dict, u, z):
    """Values of distribution ``d`` from standard uniform draws ``u`` in [0, 1) and standard
    normal draws ``z`` (each used only by the distributions that need it; either may be None).

    ``uniform``: ``u (high - low) + low``; ``loguniform``: ``exp`` of that in ``log``;
    ``normal``: ``mean + std z``.  numpy draws stay numpy float64; jax draws keep their dtype.
    """
    xp = np if isinstance(u if u is not None else z, np.ndarray) else jnp
    if d["dist"] == "normal":
        return d["mean"] + d["std"] * z
    lo, hi = d["low"], d["high"]
    if d["dist"] == "loguniform":
        lo, hi = math.log(lo), math.log(hi)
    if xp is jnp:  # in the draws' dtype, as jax.random.uniform(minval, maxval) computes it
        lo, hi = jnp.asarray(lo, u.dtype), jnp.asarray(hi, u.dtype)
    v = u * (hi - lo) + lo
    return xp.exp(v) if d["dist"] == "loguniform" else v

"""The one scan driver of every closed loop (``simulate``, the sweeps' batches, the gyro loop).

A loop is a step function ``carry, out = step(carry, inp)`` over the sample index ``k``
(``inp = k``, or ``(k, extra)`` with ``extra = block_inputs(kb)`` computed per block for a whole
block of indices ``kb``, e.g. noise drawn vectorized).  :func:`scan_samples` runs it in blocks:
``checkpoint=True`` rematerializes each block under reverse-mode autodiff (blocks of ~sqrt(T):
memory O(sqrt T)), otherwise each step (memory: one carry per step); ``group=g`` scans ``g``
samples at a time and keeps the first sample's outputs of each group (decimated trajectories;
short inner loops also run faster on CPU).  Steps with
``k >= steps`` are padding and must change nothing (the step masks them).

:func:`tree_ok` and :func:`freeze` are the divergence rule: a run whose state leaves the bound
(or turns non-finite) is frozen from there on, its last state clipped so nothing downstream
(metrics, gradients) ever sees a NaN.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def sqrt_block(steps: int) -> int:
    """The checkpoint block of ``steps`` samples: ~sqrt(steps)."""
    return max(1, int(math.ceil(math.sqrt(steps))))


def block_size(steps: int, group: int, most: int) -> int:
    """The scan block for :func:`scan_samples`: a multiple of ``group`` of at most about
    ``most`` samples, sized so that the padding past ``steps`` is under one group per block."""
    n_blocks = -(-steps // max(most, group))
    return group * -(-steps // (n_blocks * group))


def scan_samples(step, carry0, steps: int, *, block: int, group: int | None = None,
                 checkpoint: bool = False, block_inputs=None, unroll: int = 1):
    """Scan ``step`` over ``k = 0 .. n_blocks * block - 1`` (see module); ``block`` must be a
    multiple of ``group``.  Returns ``(carry, outs)``; ``outs`` (None if ``step`` returns none)
    has one row per sample (``group=None``) or per group, padding rows dropped."""
    if group is not None and block % group:
        raise ValueError(f"block={block} must be a multiple of group={group}")
    n_blocks = -(-steps // block)
    ks = jnp.arange(n_blocks * block).reshape((n_blocks, block))
    if not checkpoint:
        # each step rematerialized under reverse-mode autodiff: the backward pass keeps the
        # carry of every step instead of every intermediate, and recomputes the step from it
        # (the default objective's reverse gradient about 1.4x, the robust motion stage's 2x
        # faster).  Forward evaluation and forward mode compile to the same program as without
        step = jax.checkpoint(step)

    def run_block(carry, kb):
        xs = kb if block_inputs is None else (kb, block_inputs(kb))
        if group is None:
            return jax.lax.scan(step, carry, xs, unroll=unroll)

        def one_group(c, inp):
            c, o = jax.lax.scan(step, c, inp, unroll=unroll)
            return c, None if o is None else jax.tree.map(lambda a: a[0], o)

        split = jax.tree.map(lambda a: a.reshape((-1, group) + a.shape[1:]), xs)
        return jax.lax.scan(one_group, carry, split)

    if checkpoint:
        run_block = jax.checkpoint(run_block)
    carry, outs = jax.lax.scan(run_block, carry0, ks)
    if outs is not None:
        keep = -(-steps // (group or 1))
        outs = jax.tree.map(lambda a: a.reshape((-1,) + a.shape[2:])[:keep], outs)
    return carry, outs


def _all(pred):
    """``all`` over a small 0-/1-D array as unrolled ``&`` (fuses under vmap; a reduction
    kernel per sample does not)."""
    pred = jnp.atleast_1d(pred)
    out = pred[0]
    for i in range(1, pred.shape[0]):
        out = out & pred[i]
    return out


def tree_ok(tree, bound=None):
    """Every floating leaf finite and, with ``bound``, within it in magnitude (``|v| <= bound``
    is False for NaN and inf, so one test covers both)."""
    ok = jnp.array(True)
    for v in jax.tree.leaves(tree):
        v = jnp.asarray(v)
        if not jnp.issubdtype(v.dtype, jnp.floating):
            continue
        pred = jnp.isfinite(v) if bound is None else jnp.abs(v) <= bound
        ok = ok & (_all(pred) if v.ndim <= 1 else jnp.all(pred))
    return ok


def freeze(keep, new, old, limit):
    """``new`` where ``keep`` else ``old``, floating leaves of ``new`` clipped to ``+-limit``
    (NaN -> 0).

    ``keep`` is known before the step (not diverged so far), so the selects do not depend on
    this step's divergence test (which reduces over every leaf): XLA then computes the step once
    instead of once per carried leaf.  The step that diverges is stored clipped, so the frozen
    state and everything computed from it stay finite (also under autodiff).
    """

    def one(a, b):
        if jnp.issubdtype(a.dtype, jnp.floating):
            if isinstance(limit, (int, float)) and limit < float(jnp.finfo(a.dtype).max):
                # the same values as nan_to_num then clip (the clip takes +-inf to +-limit),
                # with one select instead of three per element
                a = jnp.clip(jnp.where(jnp.isnan(a), jnp.zeros((), a.dtype), a), -limit, limit)
            else:
                a = jnp.clip(jnp.nan_to_num(a), -limit, limit)
        return jnp.where(keep, a, b)

    return jax.tree.map(one, new, old)


def benign(keep, state, safe):
    """``state`` where ``keep`` else ``safe`` (a state known to give finite values): the inputs
    of a frozen step, so that its discarded values stay finite (double-where pattern)."""
    return jax.tree.map(lambda a, b: jnp.where(keep, a, b), state, safe)


def state_limit(dtype) -> float:
    """The clip of a diverged controller state: sqrt of the dtype's largest value."""
    return float(jnp.finfo(dtype).max) ** 0.5

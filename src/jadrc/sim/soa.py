"""Structure-of-arrays evaluation of a per-variation function over a batch (the sweeps' fast path).

``jax.vmap`` of one run's loop keeps each carried vector as an ``(N, k)`` array, and XLA's CPU
backend splits the step into many loop fusions over that layout.  This module evaluates the
*same* function with every array element held as its own ``(N,)`` array (a batch of scalars):
``x = [y, y']`` becomes two ``(N,)`` arrays, ``x[0]`` is the first, ``A @ x`` a few
multiply-adds: straight-line scalar code over contiguous batches, as a hand-written C loop.

It works on the function's jaxpr (any plant, controller, signal or metric written in
``jax.numpy``), with three kinds of element: *shared* ``()`` values that do not depend on the
variation (the reference at ``t_k``, the disturbance, a common noise sample: computed once per
step for the whole batch), *batched* ``(N,)`` arrays, and concrete values (literals, constants,
index arithmetic: evaluated at trace time, so that indices stay static).

Elementwise primitives are applied per element, reductions and ``dot_general`` unrolled, and
every data-movement primitive (slices, reshapes, broadcasts, concatenation, gathers and scatters
with static indices, ...) resolved at trace time by running it on an array of element numbers.
Calls (``jit``, custom derivatives, remat) are entered.  Anything else (a ``while`` loop, a
``cond``, dynamic indices, random bits) is *opaque*: its inputs are assembled into ordinary
batched arrays and the primitive is vmapped, exactly as ``jax.vmap`` would do, so the result is
always right; only the speed-up is lost there.  Values are those of ``jax.vmap`` up to the order
of the sums a ``dot_general`` or a reduction unrolls (float64 ~1e-15 relative).
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

__all__ = ["Elements", "to_elements", "from_elements", "eval_jaxpr", "hoisted_step",
           "opaque_primitives"]

_ELEMENTWISE = {
    "add", "sub", "mul", "div", "rem", "pow", "max", "min", "neg", "sign", "floor", "ceil",
    "round", "abs", "exp", "exp2", "log", "log1p", "expm1", "sqrt", "rsqrt", "cbrt", "sin",
    "cos", "tan", "tanh", "logistic", "atan2", "asin", "acos", "atan", "sinh", "cosh", "asinh",
    "acosh", "atanh", "integer_pow", "square", "is_finite", "not", "and", "or", "xor", "eq",
    "ne", "lt", "le", "gt", "ge", "select_n", "clamp", "convert_element_type", "nextafter",
    "erf", "erfc", "erf_inv", "lgamma", "digamma", "copy", "copy_p", "reduce_precision",
    "real", "imag", "conj", "shift_left", "shift_right_logical", "shift_right_arithmetic",
    "population_count", "jadrc_grad_guard", "jadrc_finite_tangent",
}
# data movement: which operands are data (the others must be static: indices, ...)
_MOVEMENT = {
    "slice": (0,), "squeeze": (0,), "reshape": (0,), "broadcast_in_dim": (0,),
    "concatenate": None, "stack": None, "transpose": (0,), "rev": (0,), "expand_dims": (0,),
    "gather": (0,), "dynamic_slice": (0,), "dynamic_update_slice": (0, 1), "scatter": (0, 2),
    "pad": (0, 1),
}
_REDUCE = {"reduce_sum": "add", "reduce_max": "max", "reduce_min": "min", "reduce_prod": "mul",
           "reduce_and": "and", "reduce_or": "or"}
_CALL_PARAMS = ("jaxpr", "call_jaxpr", "fun_jaxpr")


def _prim(name):
    return getattr(lax, f"{name}_p")


def _is_concrete(v):
    return not isinstance(v, jax.core.Tracer)


def _is_key(aval):
    return jax.dtypes.issubdtype(aval.dtype, jax.dtypes.prng_key)


class Elements:
    """A value of the per-variation function: ``e`` an object array of the value's shape whose
    entries are ``()`` (shared) or ``(N,)`` (batched) arrays; or, for a PRNG key array, ``whole``:
    the array itself (``(N,) + shape`` when ``batched``)."""

    __slots__ = ("e", "whole", "batched", "aval")

    def __init__(self, aval, e=None, whole=None, batched=False):
        self.aval, self.e, self.whole, self.batched = aval, e, whole, batched


def to_elements(x, batched: bool) -> Elements:
    """The elements of ``x``: batched (``x`` is ``(N,) + shape``) or shared (``x`` is ``shape``)."""
    x = jnp.asarray(x) if not jax.dtypes.issubdtype(getattr(x, "dtype", np.float32),
                                                    jax.dtypes.prng_key) else x
    shape = x.shape[1:] if batched else x.shape
    aval = jax.core.ShapedArray(shape, x.dtype)
    if _is_key(aval):
        return Elements(aval, whole=x, batched=batched)
    e = np.empty(shape, dtype=object)
    for idx in np.ndindex(*shape):
        e[idx] = x[(slice(None),) + idx] if batched else x[idx]
    return Elements(aval, e=e)


def _n_of(elems):
    for el in elems:
        if el.whole is not None:
            if el.batched:
                return el.whole.shape[0]
            continue
        for v in el.e.flat:
            if jnp.ndim(v) == 1:
                return v.shape[0]
    return None


def from_elements(el: Elements, n: int | None):
    """``el`` as one array: ``(N,) + shape`` (every element broadcast) when ``n`` is given, else
    ``shape`` (every element shared)."""
    if el.whole is not None:
        if n is None or el.batched:
            return el.whole
        return jnp.broadcast_to(el.whole, (n,) + el.whole.shape)
    shape, dtype = el.aval.shape, el.aval.dtype
    flat = list(el.e.flat)
    if n is None:
        if not flat:
            return jnp.zeros(shape, dtype)
        return jnp.stack([jnp.asarray(v, dtype) for v in flat]).reshape(shape)
    if not flat:
        return jnp.zeros((n,) + shape, dtype)
    cols = [jnp.broadcast_to(jnp.asarray(v, dtype), (n,)) for v in flat]
    return jnp.stack(cols, axis=-1).reshape((n,) + shape)


def _const(aval, value):
    if _is_key(aval):
        return Elements(aval, whole=value, batched=False)
    arr = np.asarray(value, dtype=aval.dtype).reshape(aval.shape)
    e = np.empty(arr.shape, dtype=object)
    for idx in np.ndindex(*arr.shape):
        e[idx] = arr[idx]
    return Elements(aval, e=e)


def _bind(prim, vals, params, n):
    """``prim`` on scalar operands: shared ones broadcast to ``(N,)`` if any is batched."""
    if any(jnp.ndim(v) == 1 for v in vals):
        vals = [v if jnp.ndim(v) == 1 else jnp.broadcast_to(v, (n,)) for v in vals]
    if all(_is_concrete(v) for v in vals):
        with jax.ensure_compile_time_eval():
            return prim.bind(*vals, **params)
    return prim.bind(*vals, **params)


def _typed(v, dtype):
    """A concrete python / numpy scalar as an array of the aval's dtype (so that binds see the
    jaxpr's types, never a weak promotion)."""
    if isinstance(v, (np.ndarray, np.generic, int, float, bool)):
        return np.asarray(v, dtype)
    return v


def eval_jaxpr(jaxpr, consts, args, stats=None):
    """Evaluate ``jaxpr`` (a ``jax.extend.core.Jaxpr``) on :class:`Elements`."""
    env = {}
    stats = stats if stats is not None else {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return _const(v.aval, v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = c if isinstance(c, Elements) else _const(v.aval, c)
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        outs = _eqn(eqn, ins, stats)
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _eqn(eqn, ins, stats):
    name = eqn.primitive.name
    params = eqn.params
    avals_out = [v.aval for v in eqn.outvars]
    keys = any(el.whole is not None for el in ins) or any(_is_key(a) for a in avals_out)
    if not keys:
        if name in _ELEMENTWISE:
            return [_elementwise(eqn, ins)]
        if name == "scatter-add":
            out = _scatter_add(eqn, ins)
            if out is not None:
                return out
        if name in _MOVEMENT:
            out = _movement(eqn, ins)
            if out is not None:
                return out
        if name in _REDUCE:
            return [_reduce(eqn, ins)]
        if name == "dot_general":
            return [_dot(eqn, ins)]
        if name == "iota":
            with jax.ensure_compile_time_eval():
                return [_const(avals_out[0], np.asarray(eqn.primitive.bind(**params)))]
    for p in _CALL_PARAMS:
        sub = params.get(p)
        if sub is None:
            continue
        if hasattr(sub, "jaxpr") and hasattr(sub, "consts"):  # ClosedJaxpr
            return eval_jaxpr(sub.jaxpr, sub.consts, ins, stats)
        if isinstance(sub, jcore.Jaxpr):
            return eval_jaxpr(sub, [], ins, stats)
    stats[name] = stats.get(name, 0) + 1
    return _opaque(eqn, ins)


def _elementwise(eqn, ins):
    aval = eqn.outvars[0].aval
    shape = aval.shape
    n = _n_of(ins)
    es = [np.broadcast_to(el.e, shape) if el.e.shape != shape else el.e for el in ins]
    tys = [el.aval.dtype for el in ins]
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(*shape):
        vals = [_typed(e[idx], t) for e, t in zip(es, tys)]
        out[idx] = _bind(eqn.primitive, vals, eqn.params, n)
    return Elements(aval, e=out)


def _movement(eqn, ins):
    """A data-movement primitive: run it on element numbers (needs static non-data operands)."""
    name = eqn.primitive.name
    data = _MOVEMENT[name]
    data = range(len(ins)) if data is None else data
    codes, table, offset = [], [None], 1  # code 0: a filled (out-of-bounds) zero
    for i, el in enumerate(ins):
        if i in data:
            size = el.e.size
            codes.append(np.arange(offset, offset + size, dtype=np.int32).reshape(el.e.shape))
            table.extend(el.e.flat)
            offset += size
        else:
            vals = list(el.e.flat)
            if not all(_is_concrete(v) for v in vals):
                return None  # a dynamic index: opaque
            codes.append(np.asarray([np.asarray(v) for v in vals],
                                    dtype=el.aval.dtype).reshape(el.e.shape))
    with jax.ensure_compile_time_eval():
        res = eqn.primitive.bind(*[jnp.asarray(c) for c in codes], **eqn.params)
    res = res if eqn.primitive.multiple_results else [res]
    outs = []
    for aval, r in zip((v.aval for v in eqn.outvars), res):
        r = np.asarray(r)
        e = np.empty(r.shape, dtype=object)
        zero = np.zeros((), aval.dtype)
        for idx in np.ndindex(*r.shape):
            c = int(r[idx])
            e[idx] = zero if c == 0 else table[c]
        outs.append(Elements(aval, e=e))
    return outs


def _scatter_add(eqn, ins):
    """``scatter-add`` with static indices: each update added to the element it lands on (the
    landing places found by running the primitive on element numbers; a place that two updates
    reach goes opaque)."""
    operand, idx, upd = ins
    vals = list(idx.e.flat)
    if not all(_is_concrete(v) for v in vals):
        return None
    index_np = np.asarray([np.asarray(v) for v in vals], dtype=idx.aval.dtype)
    with jax.ensure_compile_time_eval():
        index = jnp.asarray(index_np.reshape(idx.e.shape))
        # the primitive's reduction has the operand's dtype: small element numbers are exact
        dt_ = operand.aval.dtype
        zeros = jnp.zeros(operand.e.shape, dt_)
        count = np.asarray(eqn.primitive.bind(zeros, index, jnp.ones(upd.e.shape, dt_),
                                              **eqn.params))
        where = np.asarray(eqn.primitive.bind(
            zeros, index, jnp.arange(1, upd.e.size + 1, dtype=dt_).reshape(upd.e.shape),
            **eqn.params))
    if count.max(initial=0) > 1 or not jnp.issubdtype(operand.aval.dtype, jnp.number):
        return None
    n = _n_of(ins)
    dtype = eqn.outvars[0].aval.dtype
    out = operand.e.copy()
    flat_u = list(upd.e.flat)
    for pos in np.ndindex(*out.shape):
        c = int(round(float(where[pos])))
        if c:
            out[pos] = _bind(lax.add_p, [_typed(out[pos], dtype), _typed(flat_u[c - 1], dtype)],
                             {}, n)
    return [Elements(eqn.outvars[0].aval, e=out)]


def _fold(prim, vals, n, dtype):
    acc = vals[0]
    for v in vals[1:]:
        acc = _bind(prim, [_typed(acc, dtype), _typed(v, dtype)], {}, n)
    return acc


def _reduce(eqn, ins):
    (el,) = ins
    aval = eqn.outvars[0].aval
    axes = tuple(eqn.params["axes"])
    n = _n_of(ins)
    keep = [a for a in range(el.e.ndim) if a not in axes]
    moved = np.transpose(el.e, keep + list(axes))
    kshape = moved.shape[: len(keep)]
    moved = moved.reshape(kshape + (-1,))
    prim = _prim(_REDUCE[eqn.primitive.name])
    out = np.empty(kshape, dtype=object)
    for idx in np.ndindex(*kshape):
        vals = list(moved[idx])
        if not vals:
            raise NotImplementedError("an empty reduction")
        out[idx] = _fold(prim, vals, n, el.aval.dtype)
    return Elements(aval, e=out.reshape(aval.shape))


def _dot(eqn, ins):
    lhs, rhs = ins
    aval = eqn.outvars[0].aval
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    n = _n_of(ins)
    lf = [a for a in range(lhs.e.ndim) if a not in lc and a not in lb]
    rf = [a for a in range(rhs.e.ndim) if a not in rc and a not in rb]
    L = np.transpose(lhs.e, list(lb) + lf + list(lc))
    R = np.transpose(rhs.e, list(rb) + list(rc) + rf)
    bshape = L.shape[: len(lb)]
    lfs = L.shape[len(lb): len(lb) + len(lf)]
    rfs = R.shape[len(rb) + len(rc):]
    csize = int(np.prod([lhs.e.shape[a] for a in lc], dtype=int))
    L = L.reshape(bshape + (int(np.prod(lfs, dtype=int)), csize))
    R = R.reshape(bshape + (csize, int(np.prod(rfs, dtype=int))))
    dtype = aval.dtype
    mul, add = lax.mul_p, lax.add_p
    out = np.empty(bshape + (L.shape[-2], R.shape[-1]), dtype=object)
    for b in np.ndindex(*bshape):
        for i in range(L.shape[-2]):
            for j in range(R.shape[-1]):
                terms = [_bind(mul, [_conv(L[b + (i, c)], lhs.aval.dtype, dtype),
                                     _conv(R[b + (c, j)], rhs.aval.dtype, dtype)], {}, n)
                         for c in range(csize)]
                out[b + (i, j)] = _fold(add, terms, n, dtype) if terms else np.zeros((), dtype)
    return Elements(aval, e=out.reshape(aval.shape))


def _conv(v, src, dst):
    v = _typed(v, src)
    if np.dtype(src) == np.dtype(dst):
        return v
    return _bind(lax.convert_element_type_p, [v], {"new_dtype": dst, "weak_type": False,
                                                   "sharding": None}, None)


def _opaque(eqn, ins):
    """Any other primitive: vmapped over the batch on assembled arrays (as ``jax.vmap``)."""
    n = _n_of(ins)
    prim, params = eqn.primitive, eqn.params
    if n is None:
        arrays = [from_elements(el, None) for el in ins]
        with jax.ensure_compile_time_eval() if all(_is_concrete(a) for a in arrays) \
                else contextlib.nullcontext():
            res = prim.bind(*arrays, **params)
        res = res if prim.multiple_results else [res]
        return [to_elements(r, False) for r in res]
    arrays = [from_elements(el, n) if _batched(el) else from_elements(el, None) for el in ins]
    axes = [0 if _batched(el) else None for el in ins]
    res = jax.vmap(lambda *a: prim.bind(*a, **params), in_axes=axes)(*arrays)
    res = res if prim.multiple_results else [res]
    return [to_elements(r, True) for r in res]


def _batched(el):
    if el.whole is not None:
        return el.batched
    return any(jnp.ndim(v) == 1 for v in el.e.flat)


def opaque_primitives(fn, *example_args) -> dict:
    """The primitives of ``fn(*example_args)`` (per-variation arguments) that this module would
    vmap opaquely instead of unrolling, with their counts (for the benchmark and the tests)."""
    closed = jax.make_jaxpr(fn)(*example_args)
    stats = {}
    flat = jax.tree.leaves(example_args)
    args = [to_elements(jnp.broadcast_to(jnp.asarray(a), (2,) + jnp.shape(a))
                        if not jax.dtypes.issubdtype(jnp.asarray(a).dtype,
                                                     jax.dtypes.prng_key) else a, True)
            for a in flat]
    jax.eval_shape(lambda: eval_jaxpr(closed.jaxpr, closed.consts, args, stats) and None)
    return stats


def hoisted_step(step, invariant, carry, k):
    """Split ``carry = step(invariant, carry, k)`` (per-variation arguments, pytrees) into the part
    that depends on ``invariant`` only (computed once per batch, outside the time loop) and the
    rest.  Returns ``(known, unknown, res_tree)``: ``known(inv_flat) -> residuals`` and
    ``unknown(*residuals, *carry_flat, k) -> carry_flat`` as closed jaxprs."""
    from jax._src.interpreters import partial_eval as pe

    inv_flat, inv_tree = jax.tree.flatten(invariant)
    c_flat, c_tree = jax.tree.flatten(carry)

    def flat_step(*args):
        inv = jax.tree.unflatten(inv_tree, args[: len(inv_flat)])
        c = jax.tree.unflatten(c_tree, args[len(inv_flat): len(inv_flat) + len(c_flat)])
        out = step(inv, c, args[-1])
        out_flat, out_tree = jax.tree.flatten(out)
        if out_tree != c_tree:
            raise ValueError(f"the step changes the carry's structure: {c_tree} -> {out_tree}")
        return out_flat

    closed = jax.make_jaxpr(flat_step)(*inv_flat, *c_flat, k)
    unknowns = [False] * len(inv_flat) + [True] * (len(c_flat) + 1)
    known, unknown, out_uk, res_avals = pe.partial_eval_jaxpr_nounits(closed, unknowns, True)
    return known, unknown, len(res_avals), c_tree

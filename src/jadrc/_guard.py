"""A gradient guard: the identity on values, and on derivatives it replaces non-finite entries
by zero.

Why: a diverged run is frozen (:func:`jadrc.sim._loop.freeze`) and its measures carry no
gradient, so the cotangent that reaches the step where it diverged is exactly zero.  But that
step's own values may have overflowed (``v**3`` of a runaway state, ``1 / b0`` at ``b0 = 0``), and
in the backward pass ``0 * inf = NaN`` would then flow into the parameters and poison the whole
gradient (of a batch too).  Passing a step's inputs (its state and every parameter it reads)
through :func:`guard` stops that: the derivative that leaves a step is finite.  On a healthy run
(finite derivatives everywhere) it changes nothing; values are never changed, and in forward
mode it is the identity on values and keeps finite tangents as they are.

Implemented as two tiny primitives (``jax.custom_vjp`` would forbid forward mode, which the
closed loop supports): ``jadrc_grad_guard`` (identity, lowers to nothing) whose tangent goes
through ``jadrc_finite_tangent`` (``where(isfinite(t), t, 0)``, declared linear, its own
transpose).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.extend.core import Primitive
from jax.interpreters import ad, batching, mlir

__all__ = ["guard", "guard_tree"]


def _finite(x):
    return jnp.where(jnp.isfinite(x), x, jnp.zeros_like(x))


_finite_p = Primitive("jadrc_finite_tangent")
_finite_p.def_impl(_finite)
_finite_p.def_abstract_eval(lambda x: x)
mlir.register_lowering(_finite_p, mlir.lower_fun(_finite, multiple_results=False))
ad.deflinear2(_finite_p, lambda ct, x: [_finite_p.bind(ct)])
batching.defvectorized(_finite_p)

_guard_p = Primitive("jadrc_grad_guard")
_guard_p.def_impl(lambda x: x)
_guard_p.def_abstract_eval(lambda x: x)
mlir.register_lowering(_guard_p, lambda ctx, x: [x])
batching.defvectorized(_guard_p)


def _guard_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    out = _guard_p.bind(x)
    if type(t) is ad.Zero:
        return out, t
    return out, _finite_p.bind(t)


ad.primitive_jvps[_guard_p] = _guard_jvp


def guard(x):
    """``x`` unchanged; derivatives through it are made finite (see module)."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.inexact):
        return x
    return _guard_p.bind(x)


def _is_array(a):
    return isinstance(a, (jax.Array, jax.core.Tracer)) or hasattr(a, "dtype")


def guard_tree(tree):
    """:func:`guard` on every floating array leaf of ``tree`` (other leaves untouched)."""
    return jax.tree.map(
        lambda a: guard(a) if _is_array(a) and jnp.issubdtype(a.dtype, jnp.inexact) else a, tree)

"""Named access to the tunable leaves of a controller or plant pytree.

A scalar array field ``wc`` is addressed as ``"wc"``; a vector field (one value per loop of a
:class:`jadrc.DDC`) as ``"wc.1"``, ``"wc.2"``, ... (1-based); a matrix entry as ``"A.1.2"``
(row 1, column 2).  Setting values rebuilds the
pytree with ``eqx.tree_at`` (works on traced values: no recompilation, gradients flow).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp


def param_names(obj):
    """Every addressable scalar: scalar fields, and ``field.i`` for the entries of vector ones."""
    if obj is None:
        return []
    out = []
    for f in obj.__dataclass_fields__:
        v = getattr(obj, f, None)
        if not isinstance(v, jax.Array):
            continue
        if v.ndim == 0:
            out.append(f)
        elif v.ndim == 1:
            out += [f"{f}.{i + 1}" for i in range(v.shape[0])]
        elif v.ndim == 2:  # matrices (an LTI plant's A, B, C, E): row.column, 1-based
            out += [f"{f}.{i + 1}.{j + 1}" for i in range(v.shape[0]) for j in range(v.shape[1])]
    return out


def _split(name):
    """``"wc"`` -> ``("wc", None)``; ``"wc.2"`` -> ``("wc", (1,))``; ``"A.1.2"`` ->
    ``("A", (0, 1))``."""
    parts = name.split(".")
    idx = []
    while len(parts) > 1 and parts[-1].isdigit():
        idx.insert(0, int(parts.pop()) - 1)
    return ".".join(parts), (tuple(idx) if idx else None)


def get_param(obj, name):
    field, i = _split(name)
    v = getattr(obj, field)
    return v if i is None else v[i]


def set_params(obj, names, values):
    """``obj`` with each ``names[k]`` set to ``values[k]`` (dtype of the existing leaf)."""
    for name, val in zip(names, values):
        field, i = _split(name)
        old = getattr(obj, field)
        val = jnp.asarray(val).astype(old.dtype)
        new = val if i is None else old.at[i].set(val)
        obj = eqx.tree_at(lambda o, field=field: getattr(o, field), obj, new)
    return obj

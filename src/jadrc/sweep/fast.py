"""The fast path of the sweeps: each chunk's loop in structure-of-arrays form.

The general path vmaps one run's loop (:func:`jadrc.sim.closed_loop._make_loop`) over the
chunk's variations.  This path runs *the same loop* (the same step function, so every plant,
controller, signal and option the engine supports) through :mod:`jadrc.sim.soa`:

* everything that depends only on the variation (gains from the bandwidths, discretizations,
  the plant's derived constants) is computed once per chunk, outside the time loop (the step's
  jaxpr is partially evaluated on the variation's parameters);
* every carried array element is its own ``(N,)`` array, so the step is straight-line scalar
  code over the batch (few loop fusions instead of one per vector operation);
* what does not depend on the variation (the reference and its derivatives, the disturbance, a
  common noise realization) is computed once per step for the whole batch;
* only the metrics asked for are kept: the accumulators of the others leave the loop (XLA drops
  a loop-carried value that nothing reads).

Results equal the general path's (the same arithmetic; float64 to ~1e-15).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ..sim import soa
from ..sim.closed_loop import _as_signal, _make_loop, check_steps
from .variations import apply_variation

__all__ = ["fast_batch_fn", "variation_outputs", "REQUIRED_METRICS"]

#: the metrics every sweep computes (the unstable and settled flags need them)
REQUIRED_METRICS = ("final_error", "settling_time")


def sim_options(spec, cfg):
    """``(keywords, twin)``: the scenario's simulate keywords without its signals, noise and
    key (a sweep builds those per variation), and whether the noise twin runs."""
    kw = {k: v for k, v in spec.sim_kwargs.items()
          if k not in ("reference", "disturbance", "noise", "key")}
    twin = bool(cfg.noise_twin and spec.sim_kwargs.get("noise") is not None)
    return kw, twin


def _loop_parts(spec, cfg, names):
    kw, twin = sim_options(spec, cfg)
    t_final = kw.pop("t_final")
    dt = spec.controller.dt or kw.pop("dt", None)
    kw.pop("dt", None)
    steps = check_steps(t_final, dt)
    for k in ("save", "save_every", "checkpoint"):
        kw.pop(k, None)
    bound_kw = kw.pop("divergence_bound", None)
    substeps = int(kw.pop("substeps", 1))
    band = kw.pop("settle_band", 0.02)
    window = kw.pop("window", None)
    x0 = kw.pop("x0", None)
    kw.pop("controller_state", None)
    if kw:
        raise ValueError(f"the sweep's fast path does not know the scenario options {sorted(kw)}")
    dtype = jnp.result_type(float)
    win = (-jnp.inf, jnp.inf) if window is None else window

    def loop_of(row, key):
        p = apply_variation(spec, names, row)
        plant = p["plant"]
        bound = plant.divergence_bound if bound_kw is None else float(bound_kw)
        return _make_loop(plant, p["controller"], _as_signal("reference", p["reference"]),
                          _as_signal("disturbance", p["disturbance"]), p["noise"], key, x0,
                          tuple(jnp.asarray(v, dtype) for v in win), jnp.asarray(band, dtype),
                          dt=dt, steps=steps, substeps=substeps, save="metrics",
                          bound=float(bound), noise_twin=twin, materialize=True)

    return loop_of, steps


def fast_batch_fn(spec, cfg, names, metrics):
    """``fn(rows, keys) -> (metrics dict, unstable, settled, diverged, t_diverged)`` for one chunk
    (``rows`` (N, P), ``keys`` (N, 2)), ``metrics`` the names of the metrics to compute."""
    loop_of, steps = _loop_parts(spec, cfg, names)
    common = bool(cfg.common_noise)
    base_key = spec.sim_kwargs.get("key", jax.random.PRNGKey(0))

    def fn(rows, keys):
        N = rows.shape[0]
        row0 = jax.ShapeDtypeStruct(rows.shape[1:], rows.dtype)
        key0 = jax.ShapeDtypeStruct(keys.shape[1:], keys.dtype)
        carry_shape = jax.eval_shape(lambda r, k: loop_of(r, k)[0], row0, key0)

        def step(inv, carry, k):
            row, key = inv
            return loop_of(row, key)[1](carry, k)[0]

        known, unknown, n_res, c_tree = soa.hoisted_step(
            step, (row0, key0), carry_shape, jax.ShapeDtypeStruct((), jnp.int32))
        # the invariant inputs: this chunk's rows (batched); the keys shared when they are all
        # the spec's key (common noise), so that the noise is drawn once per step
        inv = [soa.to_elements(rows, True),
               soa.to_elements(base_key, False) if common else soa.to_elements(keys, True)]
        res = soa.eval_jaxpr(known.jaxpr, known.consts, inv)[-n_res:] if n_res else []
        carry0 = jax.vmap(lambda r, k: loop_of(r, k)[0])(rows, keys)
        c_leaves = jax.tree.leaves(carry0)
        c_els = [soa.to_elements(a, True) for a in c_leaves]
        avals = [el.aval for el in c_els]

        def flatten(els):
            out = []
            for el in els:
                if el.whole is not None:
                    out.append(soa.from_elements(el, N))
                else:
                    out.extend(jnp.broadcast_to(jnp.asarray(v, el.aval.dtype), (N,))
                               for v in el.e.flat)
            return tuple(out)

        def unflatten(flat):
            els, i = [], 0
            for aval in avals:
                if soa._is_key(aval):
                    els.append(soa.Elements(aval, whole=flat[i], batched=True))
                    i += 1
                    continue
                size = math.prod(aval.shape)
                e = np.empty(aval.shape, dtype=object)
                for j, idx in enumerate(np.ndindex(*aval.shape)):
                    e[idx] = flat[i + j]
                els.append(soa.Elements(aval, e=e))
                i += size
            return els

        def body(flat, k):
            outs = soa.eval_jaxpr(unknown.jaxpr, unknown.consts,
                                  [*res, *unflatten(flat), soa.to_elements(k, False)])
            return flatten(outs), None

        flatT, _ = jax.lax.scan(body, flatten(c_els), jnp.arange(steps, dtype=jnp.int32))
        carryT = jax.tree.unflatten(c_tree, [soa.from_elements(el, N)
                                             for el in unflatten(flatT)])
        return jax.vmap(lambda r, k, c: variation_outputs(
            spec, cfg, apply_variation(spec, names, r), loop_of(r, k)[2](c), metrics))(
            rows, keys, carryT)

    return fn


def variation_outputs(spec, cfg, parts, m, metrics):
    """One variation's ``(metrics dict, unstable, settled, diverged, t_diverged)`` from its
    scenario ``parts`` and :class:`jadrc.Metrics` ``m`` (both engines' rule): unstable if it
    diverged or its final error exceeds ``unstable_error`` x the reference step
    ``|r(t_end) - y(x0)|`` (absolute where the reference does not move); settled if stable and
    inside the band by ``settle_by`` of the horizon."""
    kw = spec.sim_kwargs
    t_final = kw["t_final"]
    dt = spec.controller.dt or kw["dt"]
    t_end = (check_steps(t_final, dt) - 1) * dt
    plant = parts["plant"]
    x0 = kw.get("x0")
    x0 = plant.initial_state() if x0 is None else jnp.asarray(x0, jnp.result_type(float))
    span = jnp.abs(jnp.asarray(_as_signal("reference", parts["reference"])(t_end))
                   - plant.output(x0))
    scale = jnp.where(span > 0, span, 1.0)
    unstable = m.diverged | jnp.any(m.final_error > cfg.unstable_error * scale)
    settled = ~unstable & jnp.all(m.settling_time <= cfg.settle_by * t_final)
    return {n: getattr(m, n) for n in metrics}, unstable, settled, m.diverged, m.t_diverged

"""Vectorized robustness studies: one closed-loop simulation per parameter variation.

A *variation* sets any scalar leaf of the scenario ``(plant, controller, reference, disturbance,
noise)``, addressed as ``"plant.inertia_scale"``, ``"controller.wo"``,
``"disturbance.amplitude"``, ``"noise.std"``, ... plus two derived controller targets:
``"controller.wo_ratio"`` (``wo = ratio * wc``) and ``"controller.b0_scale"`` (``b0 = scale *
b0_spec``, the b0 mismatch).  Variations are the cartesian product of the grid axes, each grid
point crossed with ``samples`` seeded Monte Carlo draws (uniform, normal, log-uniform).

Execution: ``vmap`` over variations with the metrics reduced online in the scan carry (memory
O(N), never O(N T)); the variations are cut into chunks of a fixed size (one compilation; the
last chunk is padded) and every chunk is sharded over the local JAX devices
(:class:`jax.sharding.NamedSharding` over a 1-D mesh).  On CPU, expose the cores as devices
(``jadrc sweep`` does it: ``jax.config.update("jax_num_cpu_devices", n)`` before JAX starts).
Under :func:`jax.distributed.initialize` (several processes / hosts) each process runs every
``process_count``-th chunk on its own devices and the results are all-gathered, so every
process returns the whole result.  Results do not depend on the device count or chunk size.

Per variation: the :class:`jadrc.Metrics` plus an ``unstable`` flag: diverged (the state left
the plant's bound: detected in the scan, the run frozen, no NaN), or not settled into the
scenario's settling band by ``settle_by`` of the horizon (a run that drifts away slowly, e.g.
with b0 of the wrong sign on a plant with saturation, never leaves the bound but is unstable).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .._resources import check_fits
from ..io.programs import Program
from ..sim.closed_loop import check_steps, simulate
from .config import METRICS, SweepConfig
from .fast import REQUIRED_METRICS, fast_batch_fn, sim_options, variation_outputs
from .stream import SweepStream
from .variations import apply_variation, random_draws, variation_rows

__all__ = ["SweepResult", "run_sweep", "trajectories", "chunk_memory", "estimate", "result_bytes",
           "metric_names", "ENGINES"]


@dataclass
class SweepResult:
    """Parameters and metrics of every variation (host numpy arrays, one row per variation)."""

    params: dict  # name -> (N,)
    metrics: dict  # metric -> (N,) or (N, m)
    diverged: np.ndarray
    unstable: np.ndarray
    settled: np.ndarray
    t_diverged: np.ndarray
    steps: int
    sims_per_run: int
    wall_s: float
    compile_s: float
    devices: int
    processes: int
    chunk: int
    config: SweepConfig
    engine: str = "general"
    #: with ``store = "summary"``: the online summary (params, metrics and flags are then None)
    stream: object = None

    @property
    def size(self):
        return self.stream.N if self.stream is not None else int(self.diverged.shape[0])

    @property
    def plant_steps_per_s(self):
        return self.size * self.steps * self.sims_per_run / max(self.wall_s, 1e-12)


def _run_one(spec, cfg, parts, key, save="metrics"):
    kw, twin = sim_options(spec, cfg)
    return simulate(parts["plant"], parts["controller"], reference=parts["reference"],
                    disturbance=parts["disturbance"], noise=parts["noise"], key=key, save=save,
                    noise_twin=twin, **kw)


def metric_names(spec, cfg) -> tuple:
    """The metrics a sweep computes: ``cfg.metrics`` (default all), the flags' ``final_error``
    and ``settling_time`` and ``rank_by`` always, ``u_noise_var`` only with the noise twin; in
    the order of :data:`METRICS`."""
    _, twin = sim_options(spec, cfg)
    want = set(cfg.metrics or METRICS) | set(REQUIRED_METRICS) | {cfg.rank_by}
    return tuple(m for m in METRICS if m in want and (twin or m != "u_noise_var"))


def _batch_fn(spec, cfg, names, metrics=None):
    """The general path: one run's loop, vmapped.  Returns ``fn(rows, keys) -> (metrics dict,
    unstable, settled, diverged, t_diverged)`` like :func:`jadrc.sweep.fast.fast_batch_fn`."""
    metrics = metric_names(spec, cfg) if metrics is None else metrics

    def one(row, key):
        parts = apply_variation(spec, names, row)
        return variation_outputs(spec, cfg, parts, _run_one(spec, cfg, parts, key).metrics,
                                 metrics)

    return jax.vmap(one)


def _keys(spec, cfg, index):
    base = spec.sim_kwargs.get("key", jax.random.PRNGKey(0))
    if cfg.common_noise:
        return jnp.broadcast_to(base, (index.shape[0],) + base.shape)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(index)


#: the fewest variations per device when the device count is automatic: below it a second
#: device costs more in hand-offs than it brings (on 2 cores two devices gain 1.1-1.4x from 256
#: variations on)
MIN_PER_DEVICE = 128

#: the automatic chunk per device is a multiple of this: XLA's CPU loops over a batch vectorize
#: only then (measured: 1681 variations per step 3.6x slower than 1688 on the fast path)
LANES = 16


def _auto_chunk(n_dev, n):
    # ~16k variations per device: the carry of a chunk (~100 floats each) stays in L2 / L3 and
    # the per-step loop overhead is amortized; measured flat from 4k to 100k per device
    per = min(16384, -(-n // n_dev))
    per = -(-per // LANES) * LANES
    return per * n_dev


ENGINES = ("fast", "general")


def _chunk_fn(spec, cfg, n_dev, engine=None):
    mesh = Mesh(np.asarray(jax.local_devices()[:n_dev]), ("v",))
    shard = NamedSharding(mesh, PartitionSpec("v"))
    engine = cfg.engine if engine is None else engine
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    make = fast_batch_fn if engine == "fast" else _batch_fn
    metrics = metric_names(spec, cfg)
    # kept across runs where the command line keeps programs (jadrc.io.programs)
    return Program(jax.jit(make(spec, cfg, cfg.names, metrics)), f"sweep_chunk_{engine}",
                   lambda: (make, spec, cfg, cfg.names, metrics)), shard


def chunk_memory(spec, cfg: SweepConfig, chunk: int, engine=None):
    """XLA's memory statistics (``CompiledMemoryStats``) of one chunk of ``chunk`` variations
    on one device: arguments, outputs and temporaries in bytes."""
    fn, _ = _chunk_fn(spec, cfg, 1, engine)
    dtype = jnp.result_type(float)
    key = jax.random.PRNGKey(0)
    return fn.lower(jax.ShapeDtypeStruct((chunk, len(cfg.names)), dtype),
                    jax.ShapeDtypeStruct((chunk,) + key.shape, key.dtype)).compile() \
        .memory_analysis()


def result_bytes(spec, cfg: SweepConfig) -> int:
    """About the host memory of a sweep's result: per variation its parameters, every metric
    (per output / input), the flags, and the CSV row (written from memory), in bytes; with
    ``store = "summary"`` one chunk's results and the online summary (histograms, heat-map
    cells) instead."""
    m, p = spec.plant.n_outputs, spec.plant.n_inputs
    widths = len(cfg.names) + 14 * max(m, p) + 4
    draws = 8 * cfg.samples * len(cfg.random)  # the Monte Carlo draws: O(samples)
    if cfg.store == "summary":
        from .stream import _NB

        cells = sum(len(cfg.grid[a]) * len(cfg.grid[b]) for a, b in cfg.heatmaps)
        per_chunk = min(cfg.size, cfg.chunk or 16384 * len(jax.local_devices()))
        return int(per_chunk * widths * 8 + 14 * max(m, p) * _NB * 16 + cells * 24 + draws)
    # float64 values + ~14 characters of CSV each
    return int(cfg.size * widths * (8 + 14)) + draws


def estimate(spec, cfg: SweepConfig) -> dict:
    """What a sweep will cost, before it runs: variations, plant-steps and result memory."""
    kw, twin = sim_options(spec, cfg)
    steps = check_steps(kw["t_final"], spec.controller.dt or kw["dt"])
    return {"variations": cfg.size, "steps": steps,
            "plant_steps": cfg.size * steps * (2 if twin else 1),
            "result_bytes": result_bytes(spec, cfg)}


def run_sweep(spec, cfg: SweepConfig | None = None, *, chunk: int | None = None,
              devices: int | None = None, progress=None, engine: str | None = None
              ) -> SweepResult:
    """Run every variation of ``cfg`` (default: the spec's ``[sweep]`` table).

    ``chunk``: variations per chunk (rounded up to a multiple of the device count; default
    ``cfg.chunk`` or automatic); ``devices``: number of local devices to shard over (default
    all, with at least :data:`MIN_PER_DEVICE` variations each); ``progress(done, total,
    elapsed_s)`` is called after every chunk; ``engine``: ``"fast"`` or ``"general"`` (default
    ``cfg.engine``; the same results, see :mod:`jadrc.sweep.fast`).
    """
    cfg = cfg if cfg is not None else getattr(spec, "sweep", None)
    if cfg is None:
        raise ValueError("the spec has no [sweep] table; pass a SweepConfig")
    names = cfg.names
    N = cfg.size
    summary_only = cfg.store == "summary"
    check_fits(f"a sweep of {N:,} variations", result_bytes(spec, cfg),
               "keep only the summary ([sweep] store = \"summary\": O(chunk) memory), or sweep "
               "fewer variations (grid points, samples) or in several runs")
    draws = random_draws(cfg)
    local = jax.local_devices()
    # by default every local device, but not below MIN_PER_DEVICE variations each (smaller
    # shards lose more to the per-step overhead than a second core gains)
    n_dev = max(1, min(len(local), N // MIN_PER_DEVICE)) if devices is None else int(devices)
    if not 1 <= n_dev <= len(local):
        raise ValueError(f"devices must be in [1, {len(local)}] (the local devices), got "
                         f"{devices!r}")
    chunk = chunk if chunk is not None else (cfg.chunk or None)
    if chunk is None:
        chunk = _auto_chunk(n_dev, N)
    else:
        if int(chunk) < 1:
            raise ValueError(f"chunk must be >= 1, got {chunk!r}")
        chunk = -(-int(chunk) // n_dev) * n_dev
    dtype = jnp.result_type(float)
    n_chunks = -(-N // chunk)
    P_, pid = jax.process_count(), jax.process_index()
    if summary_only and P_ > 1:
        raise ValueError("[sweep] store = \"summary\" runs in one process (the online summaries "
                         "of several processes are not merged); use store = \"all\" with "
                         "--num-processes")
    mine = list(range(pid, n_chunks, P_))
    per_proc = -(-n_chunks // P_)

    engine = cfg.engine if engine is None else engine
    fn, shard = _chunk_fn(spec, cfg, n_dev, engine)

    def inputs(c):
        lo = c * chunk
        idx = np.minimum(np.arange(lo, lo + chunk), N - 1)  # pad with the last variation
        r = jax.device_put(variation_rows(cfg, idx, draws).astype(dtype), shard)
        k = jax.device_put(_keys(spec, cfg, jnp.asarray(idx)), shard)
        return r, k

    t0 = time.perf_counter()
    compiled = fn.lower(*inputs(mine[0] if mine else 0)).compile()
    compile_s = time.perf_counter() - t0
    host = []
    stream = SweepStream(cfg, metric_names(spec, cfg), cfg.trajectories) if summary_only \
        else None

    def collect(c, out):
        h = jax.device_get(out)
        if stream is None:
            host.append(h)
            return
        n = min(chunk, N - c * chunk)  # drop the padding
        mets, unstable, settled, diverged, _ = jax.tree.map(lambda a: np.asarray(a)[:n], h)
        stream.add(np.arange(c * chunk, c * chunk + n), mets, unstable, settled, diverged)

    t0 = time.perf_counter()
    pending = None
    for j, c in enumerate(mine):
        out = compiled(*inputs(c))  # dispatched asynchronously
        if pending is not None:
            collect(*pending)
        pending = (c, out)
        if progress is not None and j > 0:
            progress(j, len(mine), time.perf_counter() - t0)
    if pending is not None:
        collect(*pending)
        if progress is not None:
            progress(len(mine), len(mine), time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    kw, twin = sim_options(spec, cfg)
    steps = check_steps(kw["t_final"], spec.controller.dt or kw["dt"])
    if stream is not None:
        return SweepResult(params=None, metrics=None, diverged=None, unstable=None,
                           settled=None, t_diverged=None, steps=steps,
                           sims_per_run=2 if twin else 1, wall_s=wall, compile_s=compile_s,
                           devices=n_dev, processes=1, chunk=chunk, config=cfg,
                           engine=engine, stream=stream)

    leaves = [np.concatenate(parts) for parts in zip(*(jax.tree.leaves(h) for h in host))] \
        if host else None
    out_shapes = compiled.out_info  # the outputs of one chunk (no second trace)
    treedef = jax.tree.structure(out_shapes)
    if P_ > 1:
        from jax.experimental import multihost_utils

        padded = []
        for i, s in enumerate(jax.tree.leaves(out_shapes)):
            a = np.zeros((per_proc * chunk,) + s.shape[1:], s.dtype)
            if leaves is not None:
                a[: leaves[i].shape[0]] = leaves[i]
            padded.append(a)
        gathered = multihost_utils.process_allgather(padded)  # each (P, per_proc*chunk, ...)
        leaves = []
        for g in gathered:
            g = np.asarray(g).reshape((P_, per_proc, chunk) + g.shape[2:])
            # chunk c lives on process c % P at position c // P
            leaves.append(np.concatenate([g[c % P_, c // P_] for c in range(n_chunks)]))
        wall = float(np.max(multihost_utils.process_allgather(np.asarray(wall))))
    leaves = [a[:N] for a in leaves]
    mets, unstable, settled, diverged, t_diverged = jax.tree.unflatten(treedef, leaves)
    metrics = {}
    for name in metric_names(spec, cfg):
        v = np.asarray(mets[name])
        metrics[name] = v[:, 0] if v.ndim == 2 and v.shape[1] == 1 else v
    rows = variation_rows(cfg, np.arange(N), draws)
    return SweepResult(params={n: rows[:, i] for i, n in enumerate(names)}, metrics=metrics,
                       diverged=np.asarray(diverged),
                       unstable=np.asarray(unstable), settled=np.asarray(settled),
                       t_diverged=np.asarray(t_diverged), steps=steps,
                       sims_per_run=2 if twin else 1, wall_s=wall, compile_s=compile_s,
                       devices=n_dev * P_, processes=P_, chunk=chunk, config=cfg,
                       engine=engine)


def trajectories(spec, res: SweepResult, index):
    """Full trajectories (``save="full"``) of the variations ``index`` (vmapped, recomputed)."""
    names = res.config.names
    dtype = jnp.result_type(float)
    index = np.asarray(index, int)
    rows = jnp.asarray(variation_rows(res.config, index), dtype)
    keys = _keys(spec, res.config, jnp.asarray(index))
    fn = jax.jit(jax.vmap(lambda r, k: _run_one(spec, res.config,
                                                apply_variation(spec, names, r), k,
                                                save="full")))
    return fn(rows, keys)

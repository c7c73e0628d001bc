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

import itertools
import math
import time
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._params import param_names, set_params
from ._schema import (
    BOOL,
    DIST_KEYS,
    INT1,
    NUM,
    NUMLIST,
    POS,
    SpecError,
    check_distribution,
    check_table,
)
from .plants import InputDelay
from .simulate import simulate

__all__ = ["SweepConfig", "SweepResult", "run_sweep", "parse_sweep_table", "SWEEP_KEYS",
           "GRID_KEYS", "RANDOM_KEYS", "METRICS", "targets"]

METRICS = ("ise", "iae", "itae", "max_abs_error", "overshoot", "settling_time", "final_error",
           "effort", "total_variation", "peak_u", "time_saturated", "u_var", "u_noise_var")

SWEEP_KEYS = {
    "samples": (INT1, 1, "Monte Carlo draws per grid point (of the [sweep.random] axes)"),
    "seed": ("integer >= 0", 0, "seed of the Monte Carlo draws"),
    "chunk": ("integer >= 0", 0, "variations per chunk (0: automatic, 16384 per device)"),
    "unstable_error": (POS, 0.5, "final |e| above this fraction of the reference step "
                       "|r_end - y0| (absolute if the reference does not move): unstable"),
    "settle_by": (POS, 0.9, "fraction of the horizon by which a run counts as settled"),
    "noise_twin": (BOOL, True, "with noise: noise-free tracking + noise-induced control "
                                "variance from a lockstep noisy twin (2 simulations per run)"),
    "common_noise": (BOOL, True, "the same noise realization for every variation"),
    "trajectories": ("integer >= 0", 3, "save the trajectories of the k best and k worst"),
    "rank_by": ("metric name", "iae", "metric ranking best / worst and shown in heat maps"),
    "cvar_alpha": (NUM, 0.9, "CVaR level: mean of the worst (1 - alpha) fraction"),
    "heatmaps": ("list of [axis, axis] pairs", None,
                 "grid axis pairs to map (default: the first two grid axes)"),
}
GRID_KEYS = {
    "values": (NUMLIST, None, "explicit values"),
    "linear": (NUMLIST, None, "[start, stop, num] linearly spaced"),
    "log": (NUMLIST, None, "[start, stop, num] log spaced (start, stop > 0)"),
}
RANDOM_KEYS = DIST_KEYS
_DERIVED = {"wo_ratio": "wo = wo_ratio * wc", "b0_scale": "b0 = b0_scale * (the spec's b0)"}


@dataclass
class SweepConfig:
    grid: dict = field(default_factory=dict)  # name -> np.ndarray of values
    random: dict = field(default_factory=dict)  # name -> {dist, low, high | mean, std}
    grid_scale: dict = field(default_factory=dict)  # name -> "linear" | "log"
    samples: int = 1
    seed: int = 0
    chunk: int = 0
    unstable_error: float = 0.5
    settle_by: float = 0.9
    noise_twin: bool = True
    common_noise: bool = True
    trajectories: int = 3
    rank_by: str = "iae"
    cvar_alpha: float = 0.9
    heatmaps: list = field(default_factory=list)

    @property
    def names(self):
        return list(self.grid) + list(self.random)

    @property
    def size(self):
        return int(np.prod([len(v) for v in self.grid.values()], dtype=np.int64)) * self.samples


# -- targets ------------------------------------------------------------------------------------

def _inner_plant(plant):
    """The plant whose parameters are swept (inside an input-delay wrapper)."""
    return plant.plant if isinstance(plant, InputDelay) else plant


def targets(spec) -> dict:
    """The sweepable names of a spec: ``{"plant.a3": ..., "controller.wo": ...}`` -> meaning."""
    kw = spec.sim_kwargs
    out = {}
    for n in param_names(_inner_plant(spec.plant)):
        if n.split(".")[0] in spec.plant_params or not spec.plant_params:
            out[f"plant.{n}"] = "plant parameter"
    for n in param_names(spec.controller):
        out[f"controller.{n}"] = "controller parameter"
    for n, meaning in _DERIVED.items():
        out[f"controller.{n}"] = meaning
    for part in ("reference", "disturbance", "noise"):
        for n in param_names(kw.get(part)):
            out[f"{part}.{n}"] = f"{part} parameter"
    return out


def _check_names(spec, names, path):
    allowed = targets(spec)
    for n in names:
        if n not in allowed:
            raise SpecError(f"{path}.{n}: not a sweepable scalar of this spec; allowed: "
                            f"{', '.join(allowed)}")
    s = set(names)
    for a, b in (("controller.wo", "controller.wo_ratio"),
                 ("controller.b0", "controller.b0_scale")):
        if a in s and b in s:
            raise SpecError(f"{path}: give {a} or {b}, not both")


def _flatten(path, tbl, leaf_keys):
    """``{"controller": {"wc": {...}}}`` and ``{"controller.wc": {...}}`` -> flat names."""
    out = {}
    for k, v in tbl.items():
        if isinstance(v, dict) and v and not (set(v) & set(leaf_keys)):
            for kk, vv in _flatten(f"{path}.{k}", v, leaf_keys).items():
                out[f"{k}.{kk}"] = vv
        else:
            out[k] = v
    return out


def _grid_values(path, d):
    kw = check_table(path, d, GRID_KEYS)
    if len(kw) != 1:
        raise SpecError(f"{path}: give exactly one of values, linear = [start, stop, num], "
                        f"log = [start, stop, num]")
    (kind, v), = kw.items()
    if kind == "values":
        if not v:
            raise SpecError(f"{path}.values: must not be empty")
        return np.asarray(v, float), "linear"
    if len(v) != 3 or v[2] < 1 or v[2] != int(v[2]):
        raise SpecError(f"{path}.{kind}: must be [start, stop, num] with an integer num >= 1, "
                        f"got {v}")
    if kind == "log":
        if v[0] <= 0 or v[1] <= 0:
            raise SpecError(f"{path}.log: start and stop must be > 0, got {v}")
        return np.geomspace(v[0], v[1], int(v[2])), "log"
    return np.linspace(v[0], v[1], int(v[2])), "linear"


def parse_sweep_table(data, spec) -> SweepConfig:
    """Validate the ``[sweep]`` table of a spec (``spec`` gives the sweepable names)."""
    if not isinstance(data, dict):
        raise SpecError("sweep: must be a table")
    kw = check_table("sweep", {k: v for k, v in data.items() if k not in ("grid", "random")},
                     {k: v for k, v in SWEEP_KEYS.items() if k not in ("rank_by", "heatmaps")},
                     extra=("rank_by", "heatmaps"))
    cfg = SweepConfig(**kw)
    if "rank_by" in data:
        if data["rank_by"] not in METRICS:
            raise SpecError(f"sweep.rank_by: must be one of {', '.join(METRICS)}, "
                            f"got {data['rank_by']!r}")
        cfg.rank_by = data["rank_by"]
    if not (0 <= cfg.cvar_alpha < 1):
        raise SpecError(f"sweep.cvar_alpha: must be in [0, 1), got {cfg.cvar_alpha}")
    if cfg.settle_by > 1:
        raise SpecError(f"sweep.settle_by: must be a fraction of the horizon in (0, 1], "
                        f"got {cfg.settle_by}")
    grid = data.get("grid", {})
    rand = data.get("random", {})
    for t, tbl in (("grid", grid), ("random", rand)):
        if not isinstance(tbl, dict):
            raise SpecError(f"sweep.{t}: must be a table keyed by target name, e.g. "
                            f"\"controller.wo\"")
    grid = _flatten("sweep.grid", grid, GRID_KEYS)
    rand = _flatten("sweep.random", rand, RANDOM_KEYS)
    _check_names(spec, list(grid) + list(rand), "sweep")
    both = set(grid) & set(rand)
    if both:
        raise SpecError(f"sweep: {sorted(both)[0]} is in both sweep.grid and sweep.random")
    for n, d in grid.items():
        cfg.grid[n], cfg.grid_scale[n] = _grid_values(f"sweep.grid.{n}", d)
    for n, d in rand.items():
        cfg.random[n] = check_distribution(f"sweep.random.{n}", d)
    if not cfg.grid and not cfg.random:
        raise SpecError("sweep: give at least one axis in [sweep.grid] or [sweep.random]")
    if cfg.random and cfg.samples < 2 and not cfg.grid:
        raise SpecError("sweep.samples: must be >= 2 for a Monte Carlo sweep")
    if "heatmaps" in data:
        hm = data["heatmaps"]
        if not isinstance(hm, list) or not all(
                isinstance(p, list) and len(p) == 2 and all(a in cfg.grid for a in p)
                and p[0] != p[1] for p in hm):
            raise SpecError(f"sweep.heatmaps: must be a list of [axis, axis] pairs of distinct "
                            f"grid axes ({', '.join(cfg.grid) or 'none'}), got {hm!r}")
        cfg.heatmaps = [tuple(p) for p in hm]
    elif len(cfg.grid) >= 2:
        cfg.heatmaps = [tuple(list(cfg.grid)[:2])]
    return cfg



# -- the variations -----------------------------------------------------------------------------

def variation_table(cfg: SweepConfig) -> dict:
    """Every variation's parameter values: ``{name: (N,) array}``, grid-major order (the
    Monte Carlo sample index varies fastest)."""
    axes = list(cfg.grid.values())
    S = cfg.samples
    cols = {}
    if axes:
        mesh = np.meshgrid(*axes, indexing="ij")
        for n, m in zip(cfg.grid, mesh):
            cols[n] = np.repeat(m.reshape(-1), S)
    G = int(np.prod([len(a) for a in axes], dtype=np.int64)) if axes else 1
    rng = np.random.default_rng(cfg.seed)
    for n, d in cfg.random.items():  # one independent stream per axis, in spec order
        r = np.random.default_rng(rng.integers(2**63))
        if d["dist"] == "uniform":
            v = r.uniform(d["low"], d["high"], S)
        elif d["dist"] == "loguniform":
            v = np.exp(r.uniform(math.log(d["low"]), math.log(d["high"]), S))
        else:
            v = r.normal(d["mean"], d["std"], S)
        cols[n] = np.tile(v, G)  # the same draws at every grid point (common random numbers)
    return cols


def _apply(spec, names, row):
    """The scenario with the variation ``row`` (one value per name) set."""
    kw = spec.sim_kwargs
    parts = {"plant": spec.plant, "controller": spec.controller,
             "reference": kw.get("reference"), "disturbance": kw.get("disturbance"),
             "noise": kw.get("noise")}
    derived = {}
    for i, n in enumerate(names):
        part, leaf = n.split(".", 1)
        if part == "controller" and leaf in _DERIVED:
            derived[leaf] = row[i]
            continue
        obj = parts[part]
        if part == "plant" and isinstance(obj, InputDelay):  # the wrapped plant's parameter
            parts[part] = eqx.tree_at(lambda o: o.plant, obj,
                                      set_params(obj.plant, [leaf], [row[i]]))
        else:
            parts[part] = set_params(obj, [leaf], [row[i]])
    c = parts["controller"]
    if "b0_scale" in derived:
        c = eqx.tree_at(lambda o: o.b0, c, (derived["b0_scale"] * spec.controller.b0)
                        .astype(c.b0.dtype))
    if "wo_ratio" in derived:
        c = eqx.tree_at(lambda o: o.wo, c, (derived["wo_ratio"] * c.wc).astype(c.wo.dtype))
    parts["controller"] = c
    return parts


# -- execution ----------------------------------------------------------------------------------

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

    @property
    def size(self):
        return int(self.diverged.shape[0])

    @property
    def plant_steps_per_s(self):
        return self.size * self.steps * self.sims_per_run / max(self.wall_s, 1e-12)


def _sim_options(spec, cfg):
    kw = {k: v for k, v in spec.sim_kwargs.items()
          if k not in ("reference", "disturbance", "noise", "key")}
    twin = cfg.noise_twin and spec.sim_kwargs.get("noise") is not None
    return kw, twin


def _run_one(spec, cfg, parts, key, save="metrics"):
    kw, twin = _sim_options(spec, cfg)
    return simulate(parts["plant"], parts["controller"], reference=parts["reference"],
                    disturbance=parts["disturbance"], noise=parts["noise"], key=key, save=save,
                    noise_twin=twin, **kw)


def _batch_fn(spec, cfg, names):
    kw, _ = _sim_options(spec, cfg)
    t_final = kw["t_final"]
    dt = spec.controller.dt or kw["dt"]
    t_end = (int(round(t_final / dt)) - 1) * dt

    def one(row, key):
        parts = _apply(spec, names, row)
        m = _run_one(spec, cfg, parts, key).metrics
        plant = parts["plant"]
        x0 = kw.get("x0")
        x0 = plant.initial_state() if x0 is None else jnp.asarray(x0, jnp.result_type(float))
        span = jnp.abs(jnp.asarray(parts["reference"](t_end)) - plant.output(x0))
        scale = jnp.where(span > 0, span, 1.0)
        unstable = m.diverged | jnp.any(m.final_error > cfg.unstable_error * scale)
        settled = ~unstable & jnp.all(m.settling_time <= cfg.settle_by * t_final)
        return m, unstable, settled

    return jax.vmap(one)


def _keys(spec, cfg, index):
    base = spec.sim_kwargs.get("key", jax.random.PRNGKey(0))
    if cfg.common_noise:
        return jnp.broadcast_to(base, (index.shape[0],) + base.shape)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(index)


def _auto_chunk(n_dev, n):
    # ~16k variations per device: the carry of a chunk (~100 floats each) stays in L2 / L3 and
    # the per-step loop overhead is amortized; measured flat from 4k to 100k per device
    per = 16384
    return max(n_dev, min(per * n_dev, -(-n // n_dev) * n_dev))


def _chunk_fn(spec, cfg, n_dev):
    mesh = Mesh(np.asarray(jax.local_devices()[:n_dev]), ("v",))
    shard = NamedSharding(mesh, PartitionSpec("v"))
    return jax.jit(_batch_fn(spec, cfg, cfg.names)), shard


def chunk_memory(spec, cfg: SweepConfig, chunk: int):
    """XLA's memory statistics (``CompiledMemoryStats``) of one chunk of ``chunk`` variations
    on one device: arguments, outputs and temporaries in bytes."""
    fn, _ = _chunk_fn(spec, cfg, 1)
    dtype = jnp.result_type(float)
    key = jax.random.PRNGKey(0)
    return fn.lower(jax.ShapeDtypeStruct((chunk, len(cfg.names)), dtype),
                    jax.ShapeDtypeStruct((chunk,) + key.shape, key.dtype)).compile() \
        .memory_analysis()


def run_sweep(spec, cfg: SweepConfig | None = None, *, chunk=None, devices=None,
              progress=None) -> SweepResult:
    """Run every variation of ``cfg`` (default: the spec's ``[sweep]`` table).

    ``chunk``: variations per chunk (rounded up to a multiple of the device count; default
    ``cfg.chunk`` or automatic); ``devices``: number of local devices to shard over (default
    all); ``progress(done, total, elapsed_s)`` is called after every chunk.
    """
    cfg = cfg if cfg is not None else getattr(spec, "sweep", None)
    if cfg is None:
        raise ValueError("the spec has no [sweep] table; pass a SweepConfig")
    names = cfg.names
    table = variation_table(cfg)
    N = cfg.size
    local = jax.local_devices()
    n_dev = len(local) if devices is None else int(devices)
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
    rows = np.stack([table[n] for n in names], axis=1).astype(dtype)  # (N, P)
    n_chunks = -(-N // chunk)
    P_, pid = jax.process_count(), jax.process_index()
    mine = list(range(pid, n_chunks, P_))
    per_proc = -(-n_chunks // P_)

    fn, shard = _chunk_fn(spec, cfg, n_dev)

    def inputs(c):
        lo = c * chunk
        idx = np.minimum(np.arange(lo, lo + chunk), N - 1)  # pad with the last variation
        r = jax.device_put(rows[idx], shard)
        k = jax.device_put(_keys(spec, cfg, jnp.asarray(idx)), shard)
        return r, k

    t0 = time.perf_counter()
    compiled = fn.lower(*inputs(mine[0] if mine else 0)).compile()
    compile_s = time.perf_counter() - t0
    host = []
    t0 = time.perf_counter()
    pending = None
    for j, c in enumerate(mine):
        out = compiled(*inputs(c))  # dispatched asynchronously
        if pending is not None:
            host.append(jax.device_get(pending))
        pending = out
        if progress is not None and j > 0:
            progress(j, len(mine), time.perf_counter() - t0)
    if pending is not None:
        host.append(jax.device_get(pending))
        if progress is not None:
            progress(len(mine), len(mine), time.perf_counter() - t0)
    wall = time.perf_counter() - t0

    leaves = [np.concatenate(parts) for parts in zip(*(jax.tree.leaves(h) for h in host))] \
        if host else None
    key = jax.random.PRNGKey(0)
    out_shapes = jax.eval_shape(fn, jax.ShapeDtypeStruct((chunk, len(names)), dtype),
                                jax.ShapeDtypeStruct((chunk,) + key.shape, key.dtype))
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
    metrics_obj, unstable, settled = jax.tree.unflatten(treedef, leaves)
    kw, twin = _sim_options(spec, cfg)
    steps = int(round(kw["t_final"] / (spec.controller.dt or kw["dt"])))
    metrics = {}
    for name in METRICS:
        if name == "u_noise_var" and not twin:
            continue
        v = np.asarray(getattr(metrics_obj, name))
        metrics[name] = v[:, 0] if v.ndim == 2 and v.shape[1] == 1 else v
    return SweepResult(params={n: table[n] for n in names}, metrics=metrics,
                       diverged=np.asarray(metrics_obj.diverged),
                       unstable=np.asarray(unstable), settled=np.asarray(settled),
                       t_diverged=np.asarray(metrics_obj.t_diverged), steps=steps,
                       sims_per_run=2 if twin else 1, wall_s=wall, compile_s=compile_s,
                       devices=n_dev * P_, processes=P_, chunk=chunk, config=cfg)


def trajectories(spec, res: SweepResult, index):
    """Full trajectories (``save="full"``) of the variations ``index`` (vmapped, recomputed)."""
    names = list(res.params)
    dtype = jnp.result_type(float)
    index = np.asarray(index, int)
    rows = jnp.asarray(np.stack([res.params[n][index] for n in names], axis=1), dtype)
    keys = _keys(spec, res.config, jnp.asarray(index))
    fn = jax.jit(jax.vmap(lambda r, k: _run_one(spec, res.config, _apply(spec, names, r), k,
                                                save="full")))
    return fn(rows, keys)


# -- summaries ----------------------------------------------------------------------------------

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def _stats(v, alpha):
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    k = max(1, int(math.ceil((1 - alpha) * v.size)))
    worst = np.sort(v)[-k:]
    q = np.quantile(v, QUANTILES)
    return {"mean": float(v.mean()), "std": float(v.std()),
            **{f"q{int(round(p * 100)):02d}": float(x) for p, x in zip(QUANTILES, q)},
            f"cvar{alpha:g}": float(worst.mean()), "worst": float(v.max()),
            "best": float(v.min())}


def summarize(res: SweepResult) -> dict:
    """Success rate and per-metric statistics over the stable variations."""
    cfg = res.config
    stable = ~res.unstable
    out = {
        "variations": res.size,
        "stable": int(stable.sum()),
        "success_rate": float(stable.mean()),
        "diverged": int(res.diverged.sum()),
        "unstable_not_diverged": int((res.unstable & ~res.diverged).sum()),
        "settled": int(res.settled.sum()),
        "settled_rate": float(res.settled.mean()),
        "axes": {n: ({"grid": cfg.grid_scale[n], "min": float(cfg.grid[n].min()),
                      "max": float(cfg.grid[n].max()), "num": int(len(cfg.grid[n]))}
                     if n in cfg.grid else dict(cfg.random[n], samples=cfg.samples))
                 for n in res.params},
        "metrics_over_stable_runs": {},
        "throughput": {"plant_steps_per_s": res.plant_steps_per_s, "wall_s": res.wall_s,
                       "compile_s": res.compile_s, "steps_per_run": res.steps,
                       "simulations_per_variation": res.sims_per_run, "devices": res.devices,
                       "processes": res.processes, "chunk": res.chunk,
                       "backend": jax.default_backend(), "jax": jax.__version__},
    }
    for name, v in res.metrics.items():
        vv = v[stable]
        if vv.ndim == 2:
            out["metrics_over_stable_runs"][name] = [_stats(vv[:, j], cfg.cvar_alpha)
                                                     for j in range(vv.shape[1])]
        else:
            out["metrics_over_stable_runs"][name] = _stats(vv, cfg.cvar_alpha)
    return out


def csv_text(res: SweepResult) -> str:
    """One row per variation: index, parameters, metrics, diverged, unstable, t_diverged."""
    cols = {"index": np.arange(res.size)}
    cols.update(res.params)
    for n, v in res.metrics.items():
        if v.ndim == 2:
            for j in range(v.shape[1]):
                cols[f"{n}_{j + 1}"] = v[:, j]
        else:
            cols[n] = v
    cols["diverged"] = res.diverged.astype(int)
    cols["unstable"] = res.unstable.astype(int)
    cols["settled"] = res.settled.astype(int)
    cols["t_diverged"] = res.t_diverged
    import io

    buf = io.StringIO()
    header = ",".join(cols)
    fmt = ["%d"] + ["%.9g"] * (len(cols) - 5) + ["%d", "%d", "%d", "%.9g"]
    np.savetxt(buf, np.column_stack([np.asarray(c, float) for c in cols.values()]), fmt=fmt,
               delimiter=",", header=header, comments="")
    return buf.getvalue()


def grid_map(res: SweepResult, a: str, b: str, metric: str):
    """Per cell of the ``(a, b)`` grid plane: the share of settled runs (stable and inside the
    settling band by ``settle_by`` of the horizon) and the median of ``metric`` over them (NaN
    where none), aggregated over every other axis and the samples."""
    cfg = res.config
    va, vb = cfg.grid[a], cfg.grid[b]
    ia = np.searchsorted(va, res.params[a]) if np.all(np.diff(va) > 0) else \
        np.array([int(np.argmin(np.abs(va - x))) for x in res.params[a]])
    ib = np.searchsorted(vb, res.params[b]) if np.all(np.diff(vb) > 0) else \
        np.array([int(np.argmin(np.abs(vb - x))) for x in res.params[b]])
    stable = res.settled
    rate = np.zeros((len(va), len(vb)))
    med = np.full((len(va), len(vb)), np.nan)
    count = np.zeros((len(va), len(vb)))
    np.add.at(rate, (ia, ib), stable.astype(float))
    np.add.at(count, (ia, ib), 1.0)
    rate = rate / np.maximum(count, 1)
    m = res.metrics[metric]
    m = m if m.ndim == 1 else m.sum(axis=1)
    order = np.lexsort((ib, ia))
    for (i, j), grp in itertools.groupby(order, key=lambda k: (ia[k], ib[k])):
        g = [k for k in grp if stable[k]]
        if g:
            med[i, j] = float(np.median(m[g]))
    return va, vb, rate, med


def rank(res: SweepResult, k: int):
    """Indices of the ``k`` best settled runs and the ``k`` worst runs that did not diverge, by
    ``config.rank_by`` (summed over loops)."""
    m = res.metrics[res.config.rank_by]
    m = m if m.ndim == 1 else m.sum(axis=1)
    stable = np.flatnonzero(res.settled)
    alive = np.flatnonzero(~res.diverged)
    best = stable[np.argsort(m[stable], kind="stable")[:k]]
    worst = alive[np.argsort(-m[alive], kind="stable")[:k]]
    return best, worst


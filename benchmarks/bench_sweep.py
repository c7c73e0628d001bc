"""Throughput of `jadrc sweep` against the ways ADRC loops are run elsewhere (printed, never
asserted).

    python benchmarks/bench_sweep.py [--sizes 1681 16384 1000000] [--steps 1000]
    python benchmarks/bench_sweep.py --summary-only 10000000 [--steps 100]

Workload: 2nd-order LADRC (ZOH current observer, wc = 4.5, wo = 20, 1 kHz) on eq. 3.7, a unit
step at 0.1 s and a +-5 pulse disturbance (5 % of a 0.4 s period from 0.5 s), N values of b0 in
[0.6, 0.9] (all stable), float32.  The sweep runs the full jadrc loop: all metrics online
(ISE ... settling time, saturation, variances), divergence detection and freezing, the
instability / settling flags.  Beside it, in the same process:

* a per-step Python loop with a numpy controller, one run at a time (how pyadrc and the PyPI
  ``adrc`` package step a controller);
* a Python loop over time, numpy-vectorized over the batch;
* a hand-vectorized C loop (``c/ladrc_loop.c``, ``-O3 -march=native``, one core) of the same
  ESO + control + RK4 arithmetic with the ISE only (no other metrics, no divergence checks);
* the same loop written by hand in JAX (``_baselines.jax_loop``: one ``lax.scan`` over tuples of
  ``(N,)`` arrays, on all devices), bare and with the work per step that a sweep must do beyond
  the arithmetic (divergence test, freeze, the flags' metrics, the ISE's diverged-run penalty),
  beside the fast path asked for the ISE only: what XLA reaches on the bare arithmetic, and the
  fast path against a hand-written loop that does the same work.

Both sweep engines run: ``fast`` (the default: the loop in structure-of-arrays form,
:mod:`jadrc.sim.soa`) and ``general`` (one run's loop, vmapped), each with its loop fusions per
step (``fusion`` instructions in the compiled time loop's body).  Every JAX number is the best
of 3 runs after compilation; "per core" divides by the cores (XLA's CPU backend spreads one
device's large loops over the idle cores too, so one device is not one core).
Peak memory: the process's peak RSS before and after the largest N, and XLA's buffer sizes for
one chunk.  ``--summary-only N`` runs just one sweep of N variations with ``store = "summary"``
(in a fresh process, so that its peak RSS is its own) and prints its rate and peak RSS.
"""

import argparse
import dataclasses
import os
import resource
import time

import jax

jax.config.update("jax_num_cpu_devices", os.cpu_count() or 1)

import tomllib  # noqa: E402

import numpy as np  # noqa: E402
from _baselines import (  # noqa: E402
    AMPLITUDE,
    DELAY,
    PERIOD,
    T_STEP,
    WIDTH,
    build_c_loop,
    c_loop,
    jax_loop,
    numpy_batch_loop,
    python_loop,
)

from jadrc import sweep as sw  # noqa: E402
from jadrc.config.spec import parse_spec  # noqa: E402
from jadrc.sweep.engine import _auto_chunk  # noqa: E402

SPEC = """
[plant]
type = "nonlinear37"
[controller]
order = 2
b0 = 1.0
wc = 4.5
wo = 20.0
dt = 0.001
[scenario]
t_final = {t_final}
[scenario.reference]
type = "step"
t0 = {t_step}
[scenario.disturbance]
type = "pulse"
amplitude = {amplitude}
period = {period}
width = {width}
delay = {delay}
bipolar = true
[sweep]
trajectories = 0
[sweep.grid]
"controller.b0" = {{ linear = [0.6, 0.9, {n}] }}
"""


def spec_for(n, steps):
    return parse_spec(tomllib.loads(SPEC.format(
        t_final=steps * 1e-3, n=n, t_step=T_STEP, amplitude=AMPLITUDE, period=PERIOD,
        width=WIDTH, delay=DELAY)))


def rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def loop_fusions(spec, engine):
    """``(fusions, split)``: the ``fusion`` instructions in the body of the compiled time loop of
    one chunk, and how many of them XLA's CPU backend splits across threads
    (``outer_dimension_partitions``: a hand-off to its thread pool and back in every step)."""
    import re

    import jax.numpy as jnp

    from jadrc.sweep.engine import _chunk_fn

    fn, _ = _chunk_fn(spec, spec.sweep, 1, engine)
    n = spec.sweep.size
    key = jax.random.PRNGKey(0)
    txt = fn.lower(jax.ShapeDtypeStruct((n, len(spec.sweep.names)), jnp.float32),
                   jax.ShapeDtypeStruct((n,) + key.shape, key.dtype)).compile().as_text()
    comps = {m.group(1): m.group(0) for m in re.finditer(r"\n(%[\w.\-]+) \(.*?\n\}", txt, re.S)}
    bodies = [comps[b] for b in set(re.findall(r"body=(%[\w.\-]+)", txt)) if b in comps]
    body = max(bodies, key=lambda b: b.count(" fusion("), default="")
    return body.count(" fusion("), body.count("outer_dimension_partitions")


def best_sweep(spec, devices, engine="fast", reps=3, cfg=None):
    best = None
    for _ in range(reps):
        r = sw.run_sweep(spec, cfg, devices=devices, engine=engine)
        if best is None or r.wall_s < best.wall_s:
            best = r
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[1681, 16384, 1000000])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--summary-only", type=int, default=None)
    args = ap.parse_args()
    steps = args.steps
    if args.summary_only:
        # 10^4 values of b0 crossed with N / 10^4 Monte Carlo draws of the plant's a3: a sweep
        # whose axes are small (a 10^8-point single grid axis alone would hold 0.8 GB)
        n_grid = min(10**4, args.summary_only)
        spec = parse_spec(tomllib.loads(SPEC.format(
            t_final=steps * 1e-3, n=n_grid, t_step=T_STEP, amplitude=AMPLITUDE, period=PERIOD,
            width=WIDTH, delay=DELAY) + '[sweep.random]\n"plant.a3" = { dist = "uniform", '
            'low = 0.9, high = 1.1 }\n'))
        cfg = dataclasses.replace(spec.sweep, store="summary",
                                  samples=max(1, args.summary_only // n_grid))
        all_gb = sw.result_bytes(spec, dataclasses.replace(cfg, store="all")) / 1e9
        before = rss_mb()
        r = sw.run_sweep(spec, cfg)
        print(f"store='summary': N={r.size:,}, {steps} steps, {r.devices} device(s): "
              f"{r.wall_s:.1f} s + {r.compile_s:.1f} s compile, {r.plant_steps_per_s:.3g} "
              f"plant-steps/s; peak RSS {before:.0f} MB before, {rss_mb():.0f} MB after "
              f"(store='all' would keep ~{all_gb:.1f} GB)")
        return
    ndev = jax.local_device_count()
    print(f"jax {jax.__version__}, {ndev} {jax.default_backend()} device(s), {os.cpu_count()} "
          f"cores, {steps} steps per run, float32")
    py = python_loop(min(steps, 2000))
    print(f"per-step Python/numpy loop (1 run): {py:.3g} plant-steps/s")
    _, npb = numpy_batch_loop(np.linspace(0.6, 0.9, 100000), min(steps, 300))
    print(f"numpy loop over time, vectorized over N=1e5: {npb:.3g} plant-steps/s")
    lib, how = build_c_loop()
    c_rate = None
    if lib is None:
        print(f"C loop: skipped ({how})")
    else:
        b0 = np.linspace(0.6, 0.9, 100000, dtype=np.float32)
        c_loop(lib, b0[:1000], steps)
        ise_c, c_rate = c_loop(lib, b0, steps)
        print(f"C loop ({how}), N=1e5, one core: {c_rate:.3g} plant-steps/s")
        ref = sw.run_sweep(spec_for(8, steps))
        ise_c8, _ = c_loop(lib, ref.params["controller.b0"].astype(np.float32), steps)
        err = np.max(np.abs(ise_c8 - ref.metrics["ise"]) / np.abs(ref.metrics["ise"]))
        print(f"  same arithmetic check: ISE of C vs jadrc, max relative difference {err:.1e}")
    cores = os.cpu_count() or 1
    print(f"{'N':>8} {'engine':>7} {'devices':>7} {'wall s':>8} {'compile s':>9} "
          f"{'plant-steps/s':>14} {'per core':>9} {'x Python':>9} {'x numpy-batch':>13} "
          f"{'x C (1 core)':>12}")
    rows = {}
    for n in args.sizes:
        spec = spec_for(n, steps)
        for engine in ("general", "fast"):
            for d in sorted({1, ndev}):
                before = rss_mb()
                r = best_sweep(spec, d, engine, reps=1 if n >= 10**6 else 3)
                rate = r.plant_steps_per_s
                rows[(n, engine, d)] = rate
                cx = f"{rate / c_rate:12.2f}" if c_rate else "           -"
                print(f"{n:>8} {engine:>7} {d:>7} {r.wall_s:8.3f} {r.compile_s:9.2f} "
                      f"{rate:14.3g} {rate / cores:9.3g} {rate / py:9.0f} {rate / npb:13.1f} "
                      f"{cx}")
                if n >= 10**6 and d == ndev:
                    mem = sw.chunk_memory(spec, spec.sweep, r.chunk // ndev, engine)
                    print(f"  N={n} {engine}: peak RSS {before:.0f} MB before, {rss_mb():.0f} MB "
                          f"after; XLA per chunk of {r.chunk // ndev} on one device: arguments "
                          f"{mem.argument_size_in_bytes / 1e6:.2f} MB, outputs "
                          f"{mem.output_size_in_bytes / 1e6:.2f} MB, temporaries "
                          f"{mem.temp_size_in_bytes / 1e6:.2f} MB")
    print("the C loop's arithmetic written by hand in JAX, bare and with the sweep's work per step "
          "(in the sweep's chunks, N padded as it pads), beside the fast path asked for the ISE "
          "only, all devices:")
    for n in args.sizes:
        reps = 1 if n >= 10**6 else 3
        chunk = _auto_chunk(ndev, n)  # the sweep's own chunks, padded as it pads them
        b0 = np.linspace(0.6, 0.9, -(-n // chunk) * chunk, dtype=np.float32)
        ise_j, bare = jax_loop(b0, steps, reps=reps, chunk=chunk)
        _, sem = jax_loop(b0, steps, semantics=True, reps=reps, chunk=chunk)
        spec = spec_for(n, steps)
        ise_only = dataclasses.replace(spec.sweep, metrics=["ise"], rank_by="ise")
        fast = best_sweep(spec, ndev, reps=reps, cfg=ise_only).plant_steps_per_s
        cx = (lambda v: f"{v / c_rate:.2f}x C") if c_rate else (lambda v: "-")
        print(f"  N={n}: hand-written, arithmetic only {bare:.3g} ({cx(bare)}); with the "
              f"sweep's divergence test, freeze and flags {sem:.3g} ({cx(sem)}); fast path, "
              f"metrics = ['ise'] {fast:.3g} ({cx(fast)}, {fast / sem:.2f}x the hand-written "
              "loop with the same work)")
        if c_rate and n == args.sizes[0]:
            ise_c, _ = c_loop(lib, b0, steps)
            err = np.max(np.abs(ise_j - ise_c)) / max(np.max(np.abs(ise_c)), 1e-30)
            print(f"  same arithmetic check: ISE of the hand-written JAX loop vs C, max difference "
                  f"{err:.1e} of the largest")
    for n in args.sizes:
        g, f = rows[(n, "general", ndev)], rows[(n, "fast", ndev)]
        print(f"N={n}: fast / general {f / g:.2f}x on {ndev} device(s)"
              + (f"; sharding speedup (fast) {f / rows[(n, 'fast', 1)]:.2f}x" if ndev > 1 else ""))
    for n in sorted({16384, *(n for n in args.sizes if n < 10**6)}):
        for engine in ("general", "fast"):
            fusions, split = loop_fusions(spec_for(n, steps), engine)
            print(f"loop fusions per step ({engine}, one device, N={n}): {fusions}, {split} of "
                  "them split across threads")
    t0 = time.perf_counter()
    r = sw.run_sweep(spec_for(10000, steps))
    print(f"end to end (compile + run) N=1e4: {time.perf_counter() - t0:.2f} s")


if __name__ == "__main__":
    main()

"""Cost of the autotune objective: gradient vs forward evaluation, compile time, end-to-end wall.

    python benchmarks/bench_autotune.py [--skip-cli]

Prints (no assertions): the objective's compile time and run time, forward-mode (jacfwd) and
reverse-mode (grad) value-and-gradient times as multiples of one forward evaluation, for the
embedded default spec (eq. 3.7, noise twin, 8 s at 1 kHz) and for the robust motion-stage spec
(16 plants), and the wall time of the default `jadrc autotune` (the main job) in fresh
processes, cold (an empty persistent compilation cache) and warm (the cache the cold run left),
split into import / gradient run (problem, compilation and iterations) / baselines / robustness
analysis / outputs (result.json, report.md and the figures), with the XLA compile time summed
from JAX's monitoring events.

    python benchmarks/bench_autotune.py --main-job-only     (only the cold / warm main job)
"""

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__" and "--child" in sys.argv:  # the main job, timed in a fresh process
    T0 = time.perf_counter()
    import jax  # noqa: E402

    from jadrc.cli.main import compilation_cache  # noqa: E402

    COMPILE = [0.0]
    jax.monitoring.register_event_duration_secs_listener(
        lambda ev, d, **kw: COMPILE.__setitem__(0, COMPILE[0] + d)
        if ev == "/jax/core/compile/backend_compile_duration" else None)

import jax
import jax.numpy as jnp
import numpy as np

from jadrc.config.spec import load_spec
from jadrc.tune import Problem

ROOT = Path(__file__).resolve().parents[1]


def best_time(fn, reps=5):
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def measure(label, spec):
    out = {}
    for mode in ("forward", "reverse"):
        p = Problem(dataclasses.replace(spec, tune=dataclasses.replace(spec.tune, mode=mode)))
        z = jnp.asarray(p.project(p.z0))
        value = jax.jit(lambda zz, p=p: p._objective(zz, p._scale_arg())[0])
        t0 = time.perf_counter()
        jax.block_until_ready(value(z))
        compile_value = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(p._grad(z, p._scale_arg()))
        compile_grad = time.perf_counter() - t0
        tf = best_time(lambda value=value, z=z: value(z))
        tg = best_time(lambda p=p, z=z: p._grad(z, p._scale_arg()))
        out[mode] = (compile_value, compile_grad, tf, tg)
    cv, cgf, tf, tgf = out["forward"]
    _, cgr, _, tgr = out["reverse"]
    print(f"{label}: {len(spec.tune.params)} parameters, {p.S} plant(s)")
    print(f"  objective compile {cv:.2f} s, forward evaluation {tf * 1e3:.1f} ms")
    print(f"  forward-mode value+grad: {tgf * 1e3:.1f} ms = {tgf / tf:.2f}x forward "
          f"(compile {cgf:.2f} s)")
    print(f"  reverse-mode value+grad: {tgr * 1e3:.1f} ms = {tgr / tf:.2f}x forward "
          f"(compile {cgr:.2f} s)")


def child(out):
    """The default main job (`jadrc autotune`'s steps) in this process; prints a JSON line."""
    compilation_cache()  # as the command line does ($JADRC_CACHE_DIR set by the parent)
    from functools import partial

    from jadrc.tune import autotune
    from jadrc.tune.outputs import warm_up, write_tuning

    t_import = time.perf_counter() - T0
    spec = load_spec()
    res = autotune(spec, background=partial(warm_up, spec))  # as `jadrc autotune` calls it
    t1 = time.perf_counter()
    write_tuning(out, spec, res, res.problem)  # as `jadrc autotune` does
    t_out = time.perf_counter() - t1
    print(json.dumps({"import_s": t_import, **getattr(res, "timings", {}), "outputs_s": t_out,
                      "compile_s": COMPILE[0], "wall_s": time.perf_counter() - T0,
                      "objective": res.final["cost"], "params": res.final["params"]}))


def main_job():
    """Cold and warm runs of the main job in fresh processes sharing one new cache dir."""
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, JADRC_CACHE_DIR=cache)
        env.pop("JADRC_NO_CACHE", None)
        rows = {}
        for label in ("cold", "warm"):
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, __file__, "--child", out], env=env,
                               capture_output=True, text=True, check=True)
            d = json.loads(r.stdout.strip().splitlines()[-1])
            d["process_s"] = time.perf_counter() - t0
            rows[label] = d
        keys = ["process_s", "import_s", "gradient_s", "baselines_s", "pid_references_s",
                "robustness_s", "outputs_s", "compile_s"]
        print("default autotune (main job) in a fresh process, s:")
        print("       " + " ".join(f"{k[:-2]:>13s}" for k in keys))
        for label, d in rows.items():
            print(f"{label:6s} " + " ".join(f"{d.get(k, float('nan')):13.2f}" for k in keys))
        c, w = rows["cold"], rows["warm"]
        print(f"objective cold {c['objective']:.7g}, warm {w['objective']:.7g}; final "
              f"{c['params']}; warm / cold process time {w['process_s'] / c['process_s']:.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-cli", action="store_true", help="skip the cold / warm main job")
    ap.add_argument("--main-job-only", action="store_true")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child)
    print(f"jax {jax.__version__}, {jax.devices()}")
    if not args.main_job_only:
        measure("default spec (eq. 3.7)", load_spec())
        measure("motion stage robust", load_spec(ROOT / "tuning" / "motion_stage_robust.toml"))
    if not args.skip_cli:
        main_job()


if __name__ == "__main__":
    main()

"""Cost of the autotune objective: gradient vs forward evaluation, compile time, end-to-end wall.

    python benchmarks/bench_autotune.py [--skip-cli]

Prints (no assertions): the objective's compile time and run time, forward-mode (jacfwd) and
reverse-mode (grad) value-and-gradient times as multiples of one forward evaluation, for the
embedded default spec (eq. 3.7, noise twin, 8 s at 1 kHz) and for the robust motion-stage spec
(16 plants), and the wall time of `jadrc autotune` on the default spec.
"""

import argparse
import subprocess
import sys
import time
from pathlib import Path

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
        spec.tune.mode = mode
        p = Problem(spec)
        z = jnp.asarray(p.project(p.z0))
        value = jax.jit(lambda zz, p=p: p._objective(zz)[0])
        t0 = time.perf_counter()
        jax.block_until_ready(value(z))
        compile_value = time.perf_counter() - t0
        t0 = time.perf_counter()
        jax.block_until_ready(p._grad(z))
        compile_grad = time.perf_counter() - t0
        tf = best_time(lambda value=value, z=z: value(z))
        tg = best_time(lambda p=p, z=z: p._grad(z))
        out[mode] = (compile_value, compile_grad, tf, tg)
    cv, cgf, tf, tgf = out["forward"]
    _, cgr, _, tgr = out["reverse"]
    print(f"{label}: {len(spec.tune.params)} parameters, {Problem(spec).S} plant(s)")
    print(f"  objective compile {cv:.2f} s, forward evaluation {tf * 1e3:.1f} ms")
    print(f"  forward-mode value+grad: {tgf * 1e3:.1f} ms = {tgf / tf:.2f}x forward "
          f"(compile {cgf:.2f} s)")
    print(f"  reverse-mode value+grad: {tgr * 1e3:.1f} ms = {tgr / tf:.2f}x forward "
          f"(compile {cgr:.2f} s)")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-cli", action="store_true")
    args = ap.parse_args()
    print(f"jax {jax.__version__}, {jax.devices()}")
    measure("default spec (eq. 3.7)", load_spec())
    measure("motion stage robust", load_spec(ROOT / "tuning" / "motion_stage_robust.toml"))
    if not args.skip_cli:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "jadrc.cli", "autotune", "--out",
                        "/tmp/jadrc-bench-autotune", "--quiet"], check=True,
                       capture_output=True)
        print(f"jadrc autotune on the default spec (process wall, baselines and figures "
              f"included): {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()

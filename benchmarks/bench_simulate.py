"""Throughput of the jitted closed loop and the cost of its gradients (printed, not asserted).

    python benchmarks/bench_simulate.py [--sizes 1000 10000 100000] [--steps 2000]

2nd-order LADRC (discrete ZOH ESO, 1 kHz) on eq. 3.7 with a pulse disturbance, a batch of b0
values vmapped, metrics only.  Baseline in the same process: a per-step Python loop with a numpy
controller, as the existing numpy ADRC packages work.
"""

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from _baselines import python_loop

import jadrc
from jadrc.plants import Nonlinear37
from jadrc.signals import PulseTrain, Step

PLANT = Nonlinear37()
DIST = PulseTrain(20.0, 4.0, 0.05, 4.0)


def make(steps):
    t_final = steps * 1e-3

    def cost(b0, wc, wo):
        c = jadrc.LADRC(2, b0, wc, wo, dt=1e-3)
        m = jadrc.simulate(PLANT, c, t_final=t_final, reference=Step(1.0), disturbance=DIST,
                           save="metrics").metrics
        return m.ise[0]

    return cost


def timeit(fn, *args, reps=3):
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    steps = args.steps
    cost = make(steps)
    print(f"jax {jax.__version__}, devices {jax.devices()}, {steps} steps per run")
    py_rate = python_loop(min(steps, 2000))
    print(f"per-step Python/numpy loop: {py_rate:.3g} plant-steps/s")
    batched = jax.jit(jax.vmap(cost, in_axes=(0, None, None)))
    for n in args.sizes:
        b0 = jnp.linspace(0.8, 1.2, n)
        t0 = time.perf_counter()
        jax.block_until_ready(batched(b0, 4.5, 20.0))
        compile_s = time.perf_counter() - t0
        s = timeit(batched, b0, 4.5, 20.0)
        rate = n * steps / s
        print(f"N={n:>7}: {s * 1e3:8.1f} ms  {rate:.3g} plant-steps/s  "
              f"({rate / py_rate:.0f}x the Python loop; first call with compile "
              f"{compile_s:.2f} s)")
    # gradient cost relative to one forward run (3 parameters)
    p = (1.0, 4.5, 20.0)
    fwd = jax.jit(cost)
    rev = jax.jit(jax.grad(cost, argnums=(0, 1, 2)))
    jf = jax.jit(jax.jacfwd(lambda v: cost(v[0], v[1], v[2])))
    tf = timeit(fwd, *p)
    tr = timeit(rev, *p)
    tj = timeit(jf, jnp.array(p))
    print(f"single run: forward {tf * 1e3:.2f} ms, reverse grad {tr * 1e3:.2f} ms "
          f"({tr / tf:.1f}x), forward-mode jacfwd {tj * 1e3:.2f} ms ({tj / tf:.1f}x)")
    # recompilation check: new values, same shapes
    t0 = time.perf_counter()
    for wc in (4.0, 4.2, 4.4):
        jax.block_until_ready(fwd(1.0, wc, 20.0))
    print(f"3 calls with new parameter values: {(time.perf_counter() - t0) * 1e3:.2f} ms "
          f"(no recompilation)")


if __name__ == "__main__":
    main()

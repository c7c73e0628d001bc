"""Cost of each practical LADRC option in a batched closed loop (printed, not asserted).

    python benchmarks/bench_features.py [--size 10000] [--steps 2000]

2nd-order LADRC at 1 kHz on 2/((s+1)(s+2)) with a step and an input disturbance, a batch of b0
values vmapped, metrics only; each option against the plain controller in the same process.
"""

import argparse
import time

import jax
import jax.numpy as jnp

import jadrc
from jadrc.plants import InputDelay, LTIPlant
from jadrc.signals import Step

OPTIONS = {
    "plain (positional)": {},
    "rate_limit": dict(rate_limit=50.0),
    "half_gain": dict(half_gain=(True, True)),
    "form=incremental": dict(form="incremental"),
    "form=error": dict(form="error"),
    "form=transfer_function": dict(form="transfer_function"),
    "Han TD": dict(td_speed=10.0),
    "fal ESO + NLSEF": dict(eso_fal_delta=0.05, sef_fal_delta=0.1),
    "delayed-input ESO (20 ms) + plant delay": dict(input_delay=0.02),
}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=10000)
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    base = LTIPlant.from_tf([2.0], [1.0, 3.0, 2.0])
    b0s = jnp.linspace(1.5, 2.5, args.size)
    print(f"jax {jax.__version__}, {jax.devices()}, N={args.size}, {args.steps} steps per run")
    ref = None
    for name, kw in OPTIONS.items():
        plant = InputDelay(base, kw["input_delay"], 1e-3) if "input_delay" in kw else base

        @jax.jit
        def batch(b0s, kw=kw, plant=plant):
            def one(b0):
                c = jadrc.LADRC(2, b0, 5.0, 25.0, dt=1e-3, u_min=-3.0, u_max=3.0, **kw)
                return jadrc.simulate(plant, c, t_final=args.steps * 1e-3, reference=Step(0.1),
                                      disturbance=Step(1.0, 0.3), save="metrics").metrics.iae
            return jax.vmap(one)(b0s)

        batch(b0s).block_until_ready()
        t0 = time.perf_counter()
        batch(b0s).block_until_ready()
        wall = time.perf_counter() - t0
        rate = args.size * args.steps / wall
        ref = ref or rate
        print(f"{name:<42} {wall * 1e3:8.1f} ms  {rate:.2e} plant-steps/s  "
              f"({rate / ref:.2f}x plain)")


if __name__ == "__main__":
    main()

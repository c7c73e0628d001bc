"""Speed and memory of the MEMS gyroscope loop (printed, not asserted).

    python benchmarks/bench_gyro.py [--t-final 0.1] [--batch 8] [--grad-steps 100000]

1. One 0.1 s run of the dissertation's loop (DDC + rate estimator, noise on, metrics only) at
   dt = 1e-7 (1e6 steps) and dt = 1e-8 (1e7 steps): wall time and steps/s, float64 and float32.
2. A vmapped batch of runs (rates x plants) against the single run in the same process.
3. The gradient of the rate error w.r.t. (tau, wo_sense, lead): forward mode, reverse mode, and
   reverse with ``checkpoint=True``; wall time and XLA's temp memory for ``--grad-steps``.
"""

import argparse
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp

from jadrc.apps import gyro
from jadrc.plants import MEMSGyro


def timed(f, *a):
    jax.block_until_ready(f(*a))  # compile
    t0 = time.perf_counter()
    jax.block_until_ready(f(*a))
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-final", type=float, default=0.1)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--grad-steps", type=int, default=100000)
    args = ap.parse_args()
    print(f"jax {jax.__version__}, {jax.devices()}")
    noise = gyro.GyroNoise()
    for x64 in (True, False):
        with jax.enable_x64(x64):
            prec = "float64" if x64 else "float32"
            single = None
            for dt in (1e-7, 1e-8):
                ctrl = gyro.dissertation_controller(dt)

                def run(p, ctrl=ctrl):
                    return gyro.simulate_gyro(p, ctrl, t_final=args.t_final, noise=noise).metrics

                steps = int(round(args.t_final / dt))
                w = timed(jax.jit(run), MEMSGyro())
                single = single or w / steps
                print(f"{prec}: one {args.t_final} s run at dt={dt:g}: {steps} steps in {w:.2f} s "
                      f"({steps / w:.3g} steps/s)")
            ctrl = gyro.dissertation_controller(1e-7)
            fr = jnp.linspace(20.0, 200.0, args.batch)
            batch = jax.vmap(lambda f: MEMSGyro.perturbed(f_rate=f))(fr)
            steps = int(round(args.t_final / 1e-7))
            w = timed(jax.jit(jax.vmap(lambda p, ctrl=ctrl: gyro.simulate_gyro(
                p, ctrl, t_final=args.t_final, noise=noise).metrics)), batch)
            per = w / (steps * args.batch)
            print(f"{prec}: vmapped batch of {args.batch}: {w:.2f} s, {1 / per:.3g} run-steps/s "
                  f"({single / per:.2f}x the single run's throughput)")

    with jax.enable_x64(True):
        plant = MEMSGyro(f_rate=200.0)
        ctrl = gyro.dissertation_controller(1e-7)
        tf = args.grad_steps * 1e-7

        def J(theta, checkpoint=False):
            tau, wo = jnp.exp(theta[0]), jnp.exp(theta[1])
            c = eqx.tree_at(lambda c: c.wo, ctrl, jnp.stack([ctrl.wo[0], wo]))
            est = gyro.RateEstimator(tau=tau, lead=theta[2] * tau)
            return gyro.simulate_gyro(plant, c, est, t_final=tf, t_rate=min(2.5e-3, tf / 2),
                                      checkpoint=checkpoint).metrics.rate_rms_err ** 2

        th = jnp.array([math.log(6.7e-5), math.log(2e7), 0.2])
        w0 = timed(jax.jit(J), th)
        print(f"gradient over {args.grad_steps} steps (3 parameters); objective alone {w0:.2f} s")
        for name, f in (("forward (jacfwd)", jax.jacfwd(J)),
                        ("reverse", jax.grad(J)),
                        ("reverse + checkpoint", jax.grad(lambda t: J(t, True)))):
            jf = jax.jit(f)
            mem = jf.lower(th).compile().memory_analysis()
            w = timed(jf, th)
            tmp = getattr(mem, "temp_size_in_bytes", float("nan")) / 1e6
            print(f"  {name:<22} {w:.2f} s ({w / w0:.1f}x the objective), temp memory {tmp:.1f} MB")


if __name__ == "__main__":
    main()

"""Cost per candidate of the auto tuner's global stage against one sequential evaluation.

    python benchmarks/bench_candidate_cost.py [--sizes 64,256,1024] [--spec PATH]

On the embedded default spec (or ``--spec``), in the default float32: the wall time of one
candidate evaluated alone (``Problem.value``, a batch of one, as the sequential optimizers and
the baselines evaluate) and per candidate of a population evaluated as one batched program
(``Problem.value_batch_unpenalized``, as :class:`jadrc.tune.search.GlobalSearch` evaluates it),
each the best of five runs after a warm-up call (compilation excluded and printed apart).
Prints both ratios: per candidate against one candidate alone (whose 16 simulations already
run as one batch), and per simulation against one simulation alone.  No assertions.
"""

import argparse
import time

import numpy as np

from jadrc.config.spec import load_spec
from jadrc.tune import Problem
from jadrc.tune.config import population_size
from jadrc.tune.search import halton


def best(fn, reps=5):
    out = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--spec", default=None, help="a spec with a [tune] table (default: embedded)")
    ap.add_argument("--sizes", default=None, help="population sizes, e.g. 64,256,1024 "
                    "(default: the spec's auto population and 4x, 16x it)")
    a = ap.parse_args()
    spec = load_spec(a.spec, tables=("tune",))
    p = Problem(spec)
    pop = population_size(spec.tune)
    sizes = [int(s) for s in a.sizes.split(",")] if a.sizes else [pop, 4 * pop, 16 * pop]
    z = p.project(p.z0)
    t0 = time.perf_counter()
    p.value(z)
    c1 = time.perf_counter() - t0
    one = best(lambda: p.value(z))
    from jadrc import simulate

    kw = dict(spec.sim_kwargs, save="metrics")
    simulate(spec.plant, spec.controller, **kw).metrics.ise.block_until_ready()
    sim1 = best(lambda: simulate(spec.plant, spec.controller,
                                 **kw).metrics.ise.block_until_ready())
    print(f"{spec.source}: {len(p.names)} parameters, {p.sims_per_eval} simulations per "
          f"candidate ({p.S} plant(s)), auto population {pop}")
    print(f"  one simulation alone (simulate, metrics only): {sim1 * 1e3:8.2f} ms")
    print(f"  one candidate alone: {one * 1e3:8.2f} ms, {one / p.sims_per_eval * 1e3:.3f} ms "
          f"per simulation  (compile {c1:.2f} s)")
    d = len(p.names)
    for n in sizes:
        Z = p.lo + halton(n, d, 0) * (p.hi - p.lo)
        t0 = time.perf_counter()
        p.value_batch_unpenalized(Z)
        cn = time.perf_counter() - t0
        tb = best(lambda Z=Z: p.value_batch_unpenalized(Z))
        per = tb / n
        per_sim = per / p.sims_per_eval
        print(f"  batch of {n:5d}: {tb * 1e3:9.1f} ms, {per * 1e3:7.3f} ms per candidate "
              f"(1/{one / per:.1f} of one candidate alone), {per_sim * 1e3:.3f} ms per "
              f"simulation (1/{sim1 / per_sim:.1f} of one simulation alone)  "
              f"(compile {cn:.2f} s)")


if __name__ == "__main__":
    main()

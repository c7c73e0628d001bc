"""``jadrc simulate``."""

from __future__ import annotations

import sys
import time

from ._common import EXIT_DIVERGED, OutDir


def run(args) -> int:
    from ..config.spec import load_spec
    from ..sim.closed_loop import simulate
    from ..sim.outputs import write_simulation

    spec = load_spec(args.spec, tables=())  # [tune] and [sweep] are ignored here
    out = OutDir(args.out, "simulate")
    from .._resources import human_bytes
    from ..sim.closed_loop import check_steps, trajectory_bytes

    kw = spec.sim_kwargs
    steps = check_steps(kw["t_final"], spec.controller.dt or kw["dt"])
    need = trajectory_bytes(spec.plant, spec.controller, steps)
    if need > 100e6:  # a long run says what it will hold before it starts
        print(f"jadrc simulate: {steps:,} samples: about {human_bytes(need)} of trajectories in "
              "memory (and in trajectories.npz)", file=sys.stderr)
    t0 = time.perf_counter()
    res = simulate(spec.plant, spec.controller, **spec.sim_kwargs)
    res.metrics.ise.block_until_ready()
    wall = time.perf_counter() - t0
    m = write_simulation(out.path, spec, res, wall, figures=not args.no_figures)
    out.finish()
    print(f"jadrc simulate: {spec.source}: {res.t.shape[0]} samples in {wall:.2f} s; "
          f"ISE {m['ise']}, IAE {m['iae']}, peak |u| {m['peak_u']}; wrote {args.out}/")
    if m["diverged"]:
        print(f"jadrc: simulation DIVERGED at t = {m['t_diverged']:.4g} s (state frozen from "
              f"there; its tracking measures are penalized as the worst run within the "
              f"divergence bound over the whole horizon: see jadrc.sim.metrics)", file=sys.stderr)
        return EXIT_DIVERGED
    return 0

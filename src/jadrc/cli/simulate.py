"""``jadrc simulate``."""

from __future__ import annotations

import sys
import time

from ._common import EXIT_DIVERGED, OutDir


def pick_scenario(spec, name):
    """``spec`` running the scenario ``name`` of its ``[[scenario]]`` list (``None``: the
    first; the others are named on stderr)."""
    import dataclasses

    from ..config.spec import SpecError

    names = [sc.name for sc in spec.scenarios]
    if name is None:
        if len(names) > 1:
            print(f"jadrc simulate: the spec has {len(names)} scenarios ({', '.join(names)}); "
                  f"running {names[0]!r} (--scenario NAME for another)", file=sys.stderr)
        return spec
    if name not in names:
        raise SpecError(f"--scenario: {name!r} is not a scenario of {spec.source}; its "
                        f"scenarios: {', '.join(map(repr, names))}")
    sc = spec.scenarios[names.index(name)]
    return dataclasses.replace(spec, sim_kwargs=sc.sim_kwargs, scenarios=(sc,))


def run(args) -> int:
    from ..config.spec import load_spec
    from ..sim.closed_loop import simulate
    from ..sim.outputs import write_simulation

    spec = load_spec(args.spec, tables=())  # [tune] and [sweep] are ignored here
    spec = pick_scenario(spec, getattr(args, "scenario", None))
    out = OutDir(args.out, "simulate")
    from .autotune import _quick_b0_check

    sign = _quick_b0_check(spec)
    if sign:
        print(f"jadrc simulate: warning: {sign}", file=sys.stderr, flush=True)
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
    if m.get("diverged_reason"):
        print(f"jadrc: simulation DIVERGED: {m['diverged_reason']} (the plant's absolute bound "
              f"{spec.plant.divergence_bound:g} was not reached; the metrics are of the run as "
              "it went)", file=sys.stderr)
        return EXIT_DIVERGED
    if m["diverged"]:
        print(f"jadrc: simulation DIVERGED at t = {m['t_diverged']:.4g} s (state frozen from "
              f"there; its tracking measures are penalized as the worst run within the "
              f"divergence bound over the whole horizon: see jadrc.sim.metrics)", file=sys.stderr)
        return EXIT_DIVERGED
    return 0

"""``jadrc autotune`` (a controller spec, or a ``[gyro]`` rate-estimator spec)."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path


def _is_rate_spec(path) -> bool:
    from ..apps.gyro.tune import is_rate_spec

    try:
        return is_rate_spec(tomllib.loads(Path(path).read_text()))
    except (OSError, tomllib.TOMLDecodeError):
        return False  # load_spec reports it


def run(args) -> int:
    from ..config.spec import load_spec
    from ..tune import Problem, autotune
    from ..tune.outputs import write_tuning

    if args.spec is not None and _is_rate_spec(args.spec):
        return run_rate(args)
    spec = load_spec(args.spec)
    if spec.tune is None:
        raise ValueError(f"spec: {spec.source} has no [tune] table (see jadrc autotune --help)")
    over = {k: v for k, v in (("iterations", args.iterations), ("seed", args.seed))
            if v is not None}
    if over:
        spec = dataclasses.replace(spec, tune=dataclasses.replace(spec.tune, **over))
    res = autotune(spec, progress=not args.quiet, baselines=not args.no_baselines)
    problem = Problem(spec)
    write_tuning(args.out, spec, res, problem, figures=not args.no_figures)
    f, i = res.final, res.initial
    print(f"jadrc autotune: {spec.source}: objective {i['cost']:.6g} -> {f['cost']:.6g} with "
          f"{', '.join(f'{k}={v:.4g}' for k, v in f['params'].items())} "
          f"({res.simulations} simulations, {res.wall_s:.1f} s)"
          f"{' [interrupted]' if res.interrupted else ''}; wrote {args.out}/")
    for k, b in res.baselines.items():
        print(f"  baseline {k:<16} objective {b['cost']:.6g}  ({b.get('simulations', '')} sims)")
    return 130 if res.interrupted else 0


def run_rate(args) -> int:
    from ..apps.gyro.outputs import write_rate_tuning
    from ..apps.gyro.tune import RateProblem, autotune_rate, load_rate_spec

    spec = load_rate_spec(args.spec)
    if args.iterations is not None:
        if args.iterations < 0:
            raise ValueError(f"--iterations must be >= 0, got {args.iterations}")
        spec = dataclasses.replace(spec, iterations=args.iterations)
    if args.seed is not None:
        spec = dataclasses.replace(spec, seed=args.seed)
    problem = RateProblem(spec)
    res = autotune_rate(spec, progress=not args.quiet, problem=problem)
    out = Path(args.out)
    write_rate_tuning(out, spec, res, problem, figures=not args.no_figures)
    d, f = res["dissertation"], res["final"]
    print(f"jadrc autotune: {spec.source}: mean-square rate error {res['initial_cost']:.4g} -> "
          f"{res['final_cost']:.4g} with "
          f"{', '.join(f'{k}={v:.4g}' for k, v in res['final_params'].items())}; mean RMS error "
          f"{d['mean_rms_err_pct']:.3f} % (dissertation) -> {f['mean_rms_err_pct']:.3f} %, max "
          f"peak {d['max_peak_err_pct']:.3f} % -> {f['max_peak_err_pct']:.3f} % "
          f"({res['wall_s']:.1f} s){' [interrupted]' if res['interrupted'] else ''}; wrote {out}/")
    return 130 if res["interrupted"] else 0

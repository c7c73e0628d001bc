"""``jadrc autotune`` (a controller spec, or a ``[gyro]`` rate-estimator spec)."""

from __future__ import annotations

import dataclasses
import math
import sys
import tomllib
from functools import partial
from pathlib import Path

from ._common import EXIT_FAILED, OutDir


def _is_rate_spec(path) -> bool:
    from ..apps.gyro.tune import is_rate_spec

    try:
        return is_rate_spec(tomllib.loads(Path(path).read_text()))
    except (OSError, tomllib.TOMLDecodeError):
        return False  # load_spec reports it


def _overrides(args, keys) -> dict:
    """``--iterations`` / ``--seed`` checked by the same rule as the spec keys."""
    from .._schema import check_value

    return {k: check_value(f"--{k}", keys[k][0], v)
            for k, v in (("iterations", args.iterations), ("seed", args.seed)) if v is not None}


def _tag(args, out: OutDir, interrupted: bool) -> str:
    """Where an interrupted run writes: beside a complete earlier result, never over it."""
    if interrupted and out.has("result.json"):
        import json

        try:
            earlier = json.loads((out.path / "result.json").read_text())
        except (OSError, ValueError):
            return ""
        if not earlier.get("interrupted", True):
            return "interrupted"
    return ""


def _b0_sign(spec, ctrl):
    """:func:`jadrc.analysis.robustness.b0_sign_problem` of ``ctrl`` with the spec's nominal
    plant at the scenario's operating point (float64 host analysis), or None."""
    import jax

    from ..analysis.robustness import b0_sign_problem
    from ..tune.result import operating_point

    with jax.enable_x64(True):
        return b0_sign_problem(ctrl, spec.plant, operating_point(spec))


def _quick_b0_check(spec):
    """The start's b0 sign, for plants whose linearization costs nothing (LTI, process)."""
    from ..plants import InputDelay, LTIPlant, ProcessPlant

    p = spec.plant.plant if isinstance(spec.plant, InputDelay) else spec.plant
    if isinstance(p, (LTIPlant, ProcessPlant)):
        return _b0_sign(spec, spec.controller)
    return None


def _all_diverged_hint(spec, res, problem, rob) -> str:
    if rob.get("available") and rob.get("stable"):
        ms = f", Ms {rob['ms']:.3g}" if rob.get("ms") is not None else ""
        return (f"every run of the final point diverged ({res.final['diverged_runs']} of "
                f"{problem.S} plant(s)) while the linear analysis calls its nominal loop "
                f"stable{ms}: most likely the plant's integration is unstable at this sample "
                "time (a plant pole much faster than 1/dt); raise [scenario] substeps (RK4 "
                "substeps per sample, e.g. 10) and re-run")
    b0 = getattr(spec.controller, "b0", None)
    b0s = "" if b0 is None else f" (spec b0 = {', '.join(f'{v:g}' for v in _flat(b0))})"
    return (f"every run of the final point diverged ({res.final['diverged_runs']} of "
            f"{problem.S} plant(s)), and so did the baselines' best: no usable tuning.  Check "
            f"the sign of b0{b0s} (it must have the sign of the plant's input gain), its size, "
            "[tune.bounds] (wc and wo small enough for the sample time) and wo/wc (>= 2-3); "
            "`jadrc simulate` of the spec shows the divergence")


def _flat(v):
    import numpy as np

    return np.ravel(np.asarray(v, dtype=float)).tolist()


def run(args) -> int:
    from ..config.spec import load_spec
    from ..tune import autotune
    from ..tune.config import TUNE_KEYS, population_size
    from ..tune.outputs import write_tuning

    out = None
    if getattr(args, "from_step", None) is not None:
        if args.spec is not None:
            raise ValueError("give a spec or --from-step DATA.csv, not both")
        out = OutDir(args.out, "autotune")
        path = _from_step(args, out)
        if path is None:
            return EXIT_FAILED
        args.spec = str(path)
    if args.spec is not None and _is_rate_spec(args.spec):
        return run_rate(args)
    spec = load_spec(args.spec, tables=("tune",))  # a [sweep] table is ignored here
    if spec.tune is None:
        raise ValueError(f"spec: {spec.source} has no [tune] table (see jadrc autotune --help)")
    over = _overrides(args, TUNE_KEYS)
    if over:
        spec = dataclasses.replace(spec, tune=dataclasses.replace(spec.tune, **over))
    out = out or OutDir(args.out, "autotune")
    sign = _quick_b0_check(spec)
    if sign:
        print(f"jadrc autotune: warning: the start's {sign}", file=sys.stderr, flush=True)
    low = low_ratio_text(spec.controller)
    if low:
        print(f"jadrc autotune: warning: the start's {low}", file=sys.stderr, flush=True)
    if not args.quiet:
        t = spec.tune
        local = "slsqp" if t.robustness.active else "lbfgs"
        how = (f"auto: {local} from the start, {population_size(t)} candidates"
               + (f" + {t.generations} CMA-ES generations" if t.generations else "")
               + f", polish {t.polish_starts} x {t.polish_iterations}, then {local} from the "
               f"best ({t.iterations} iterations each)") if t.optimizer == "auto" else \
            f"{t.optimizer}, {t.iterations} iterations"
        print(f"jadrc autotune: {spec.source}: tuning {', '.join(spec.tune.params)} "
              f"({how}); Ctrl-C stops and keeps the best so far", file=sys.stderr, flush=True)
    from ..tune.outputs import warm_up

    res = autotune(spec, progress=not args.quiet, baselines=not args.no_baselines,
                   background=None if args.no_figures else partial(warm_up, spec))
    problem = res.problem  # the tuned problem (built once: 0.7-1.6 s warm)
    tag = _tag(args, out, res.interrupted)
    write_tuning(out.path, spec, res, problem, figures=not args.no_figures, tag=tag)
    if not tag:
        out.finish(remove_stale=not res.interrupted)
    where = f"{args.out}/" + (f" (as *.{tag}.*: the complete earlier result is kept)"
                              if tag else "")
    f, i = res.final, res.initial
    print(f"jadrc autotune: {spec.source}: objective {i['cost']:.6g} -> {f['cost']:.6g} with "
          f"{', '.join(f'{k}={v:.4g}' for k, v in f['params'].items())} "
          f"({res.simulations} simulations, {res.wall_s:.1f} s)"
          f"{' [interrupted]' if res.interrupted else ''}; wrote {where}")
    for k, b in res.baselines.items():
        print(f"  baseline {k:<16} objective {b['cost']:.6g}  ({b.get('simulations', '')} sims)")
    for k, b in res.references.items():
        print(f"  reference {k:<15} objective {b['cost']:.6g}  ({b.get('simulations', '')} sims"
              f"{_ms_text(b)}; " + ", ".join(f"{n}={v:.4g}" for n, v in b["params"].items())
              + ")")
    if f.get("adopted_from"):
        print(f"jadrc autotune: note: the baseline {f['adopted_from']} beat every point the "
              "tuner evaluated: it is the final point", file=sys.stderr)
    for note in problem.notes:
        print(f"jadrc autotune: warning: {note}", file=sys.stderr)
    for n, side in f.get("on_bound", {}).items():
        print(f"jadrc autotune: warning: {n} ended at its {side} bound "
              f"{f['params'][n]:.4g}: widen [tune.bounds]", file=sys.stderr)
    import numpy as np

    low = low_ratio_text(problem.controller(np.exp(np.asarray(problem.z_of(f["params"])))))
    if low:
        print(f"jadrc autotune: warning: the final {low}", file=sys.stderr)
    if res.interrupted:
        return 130
    rob = f.get("robustness") or {}
    unstable = bool(rob.get("available")) and not rob.get("stable")
    sign = None
    if unstable or f["diverged_runs"]:  # the first cause to check (the end's b0 test)
        sign = _b0_sign(spec, problem.controller(
            np.exp(np.asarray(problem.z_of(f["params"])))))
        if sign:
            print(f"jadrc: error: {sign}", file=sys.stderr)
    if f["diverged_runs"] == problem.S:
        print(f"jadrc: error: {_all_diverged_hint(spec, res, problem, rob)}", file=sys.stderr)
        return EXIT_FAILED
    if unstable:
        print("jadrc: error: the final loop is UNSTABLE by the linear analysis of the nominal "
              "plant" + (f" (linearized at r = {rob['operating_point']['r']:g})"
                         if rob.get("linearized") else "")
              + f": not a usable controller (the report in {args.out}/ shows it). "
              + ("Fix b0's sign first" if sign else
                 "Check b0 (sign and size), the sample time and [tune.bounds]")
              + "; exit 4", file=sys.stderr)
        return EXIT_FAILED
    cons = f.get("constraints", {})
    unmet = {k: c for k, c in cons.items() if not c["met"]}
    slsqp = spec.tune.optimizer in ("slsqp", "auto")  # auto: SLSQP is its local stage
    if unmet:
        what = "; ".join(
            f"{k} {'<=' if c['sense'] == 'max' else '>='} {c['bound']:g} "
            f"(reached {'none' if c['value'] is None else format(c['value'], '.4g')})"
            for k, c in unmet.items())
        print(f"jadrc: error: [tune.robustness] not met: {what}; the least-violating point is "
              f"kept in {args.out}/. Relax the bound, widen [tune.bounds] or "
              + ("raise tune.population" if spec.tune.optimizer == "auto" else
                 "add starts (tune.multi_start)")
              + ("" if slsqp else ", or take the constraints as "
                 'constraints (tune.optimizer = "slsqp")'),
              file=sys.stderr)
        return EXIT_FAILED
    binding = [k for k, c in cons.items() if _binds(c)]
    if binding and not slsqp and not args.quiet:
        print(f"jadrc autotune: note: [tune.robustness] {', '.join(binding)} binds at the "
              f"answer; tune.optimizer = \"slsqp\" takes binding constraints as constraints, "
              f"usually in far fewer simulations than the {spec.tune.optimizer} run's penalty",
              file=sys.stderr)
    return 0


#: below this wo / wc the observer is barely faster than the loop it serves (the divergence
#: hint's ">= 2-3"): flagged at the start and at the end
LOW_WO_RATIO = 2.0


def low_ratio_text(ctrl) -> str:
    """A warning when the controller's ``wo / wc`` (any loop's) is below
    :data:`LOW_WO_RATIO`, else ``""``."""
    import numpy as np

    wo, wc = getattr(ctrl, "wo", None), getattr(ctrl, "wc", None)
    if wo is None or wc is None:
        return ""
    try:
        r = np.atleast_1d(np.asarray(wo, dtype=float)) / np.atleast_1d(np.asarray(wc,
                                                                              dtype=float))
    except (TypeError, ValueError):
        return ""
    if not np.all(np.isfinite(r)) or float(np.min(r)) >= LOW_WO_RATIO:
        return ""
    return (f"wo/wc = {float(np.min(r)):.3g}: the observer is barely faster than the loop "
            f"(>= 2-3 usual; below it the estimate lags the loop it serves: poor margins, "
            "peaking); keep the ratio with [[tune.constraints]] num = \"wo\", den = \"wc\", "
            "min_ratio = 3")


def _ms_text(b) -> str:
    """``", Ms ..."`` of a reference point: the nominal plant's, and where ``[tune.robustness]
    ms`` is set the batch's worst, which the bound is judged on (and whether it is met)."""
    ms = (b.get("robustness") or {}).get("ms")
    c = (b.get("constraints") or {}).get("ms")
    if ms is None:
        return ""
    if c is None or c.get("value") is None:
        return f", Ms {ms:.3g}"
    return (f", Ms {ms:.3g} nominal, {c['value']:.3g} worst of the batch"
            + ("" if c["met"] else f" > {c['bound']:g}: the bound is NOT met"))


def _binds(c, rel=0.01):
    """A met constraint whose worst-case value lies within ``rel`` of its bound."""
    v, b = c.get("value"), c["bound"]
    if v is None:
        return False
    return v >= b * (1 - rel) if c["sense"] == "max" else v <= b * (1 + rel)


def _u_range(text, u):
    """The actuator's ``(lo, hi)`` from ``--u-range LO,HI``; without it the record's own input
    range, with a warning."""
    import numpy as np

    if text is None:
        lo, hi = float(np.min(u)), float(np.max(u))
        print(f"jadrc autotune: warning: no --u-range: the actuator is taken to span the "
              f"record's own input range {lo:g} .. {hi:g}, so the tuned loop may only move it "
              "there; give the actuator's real range (e.g. --u-range 0,100)", file=sys.stderr)
        return (lo, hi) if lo < hi else None
    try:
        lo, hi = (float(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"--u-range: give LO,HI (two numbers in the record's input units, "
                         f"e.g. 0,100), got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"--u-range: give LO,HI with LO < HI (the actuator's range in the "
                         f"record's input units), got {text}")
    return lo, hi


def _from_step(args, out):
    """Identify, write spec.toml / identify.json / fit.png into ``--out``; returns the spec's
    path (None: a poor fit, nothing tuned)."""
    from types import SimpleNamespace

    from ..analysis.identify import write_identify
    from ..io import files
    from ..tune.from_step import spec_from_fit
    from . import identify

    if args.order not in ("auto", "1", "2"):
        raise ValueError(f"--order must be auto, 1 or 2, got {args.order!r}")
    if args.robust_samples < 1:
        raise ValueError(f"--robust-samples must be >= 1, got {args.robust_samples}")
    if args.sample_time is not None and not args.sample_time > 0:
        raise ValueError(f"--sample-time must be > 0 s, got {args.sample_time}")
    order = None if args.order == "auto" else int(args.order)
    if args.u_range is not None:  # its form, before the identification (its values after)
        _u_range(args.u_range, None)
    ia = SimpleNamespace(data=args.from_step, model=args.model, order=None, dt=args.dt,
                         columns=args.columns, no_delay=False, min_fit=0.8, settling_time=None,
                         wo_ratio=5.0)
    t, u, y, fit = identify.fit_record(ia)
    problems = identify.report(ia, t, fit)
    if problems and not args.accept:
        print("jadrc: error: poor fit: nothing tuned (--accept tunes from it anyway); exit 4",
              file=sys.stderr)
        return None
    u_range = _u_range(args.u_range, u)
    text = spec_from_fit(fit, args.from_step, ms=args.ms, order=order, dt=args.sample_time,
                         samples=args.robust_samples, iterations=args.iterations or 30,
                         u_range=u_range)
    write_identify(out.path, t, u, y, fit, identify.fit_result(args.from_step, fit, problems),
                   None, figures=not args.no_figures)
    path = files.atomic_write_text(out.path / "spec.toml", text)
    print(f"jadrc autotune: wrote {path} (the generated spec; edit and re-run it)",
          file=sys.stderr)
    return path


def run_rate(args) -> int:
    from ..apps.gyro.outputs import write_rate_tuning
    from ..apps.gyro.tune import (
        GYRO_KEYS,
        TUNE_KEYS,
        RateProblem,
        autotune_rate,
        load_rate_spec,
    )

    spec = load_rate_spec(args.spec)
    over = _overrides(args, {**GYRO_KEYS, **TUNE_KEYS})
    if over:
        spec = dataclasses.replace(spec, **over)
    out = OutDir(args.out, "autotune")
    problem = RateProblem(spec)
    res = autotune_rate(spec, progress=not args.quiet, problem=problem)
    tag = _tag(args, out, res.interrupted)
    if tag:
        out_path = out.path / "interrupted"
        where = f"{out_path}/ (the complete earlier result in {args.out}/ is kept)"
    else:
        out_path, where = out.path, f"{args.out}/"
    write_rate_tuning(out_path, spec, res, problem, figures=not args.no_figures)
    if not tag:
        out.finish(remove_stale=not res.interrupted)
    d, i, f = res.baselines["dissertation"], res.initial, res.final
    print(f"jadrc autotune: {spec.source}: mean-square rate error {i['cost']:.4g} -> "
          f"{f['cost']:.4g} with "
          f"{', '.join(f'{k}={v:.4g}' for k, v in f['params'].items())}; mean RMS error "
          f"{d['mean_rms_err_pct']:.3f} % (dissertation) -> {f['mean_rms_err_pct']:.3f} %, max "
          f"peak {d['max_peak_err_pct']:.3f} % -> {f['max_peak_err_pct']:.3f} % "
          f"({res.wall_s:.1f} s){' [interrupted]' if res.interrupted else ''}; wrote {where}")
    return 130 if res.interrupted else 0

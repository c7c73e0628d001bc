"""``jadrc identify``."""

from __future__ import annotations

import math
import sys

from ._common import EXIT_FAILED, OutDir


def check_args(args):
    if not 0.0 <= args.min_fit < 1.0:
        raise ValueError(f"--min-fit must be in [0, 1), got {args.min_fit}")
    if args.order is not None and args.order < 1:
        raise ValueError(f"--order must be an integer >= 1, got {args.order}")
    if args.settling_time is not None and not (args.settling_time > 0
                                               and math.isfinite(args.settling_time)):
        raise ValueError(f"--settling-time must be a positive time in seconds, got "
                         f"{args.settling_time}")
    if not (args.wo_ratio > 1 and math.isfinite(args.wo_ratio)):
        raise ValueError(f"--wo-ratio must be > 1 (the usual range is 3 to 10), got "
                         f"{args.wo_ratio}")


def models_of(args):
    """The candidate models: ``--model`` (``auto``: fopdt, sopdt, ipdt); a bare ``--order N``
    fits the PTn model ``K e^(-Ls)/(Ts+1)^N`` of earlier versions."""
    from ..analysis.process_id import MODELS

    m = args.model
    if m == "auto":
        return (f"pt{args.order}",) if args.order is not None else MODELS
    return (m,)


def fit_record(args):
    """Load the CSV and fit: ``(t, u, y, fit)``."""
    from ..analysis.identify import load_step_csv
    from ..analysis.process_id import identify_process

    cols = None if args.columns is None else [c.strip() for c in args.columns.split(",")]
    t, u, y = load_step_csv(args.data, dt=args.dt, columns=cols)
    fit = identify_process(t, u, y, models=models_of(args), delay=not args.no_delay)
    return t, u, y, fit


def report(args, t, fit) -> list:
    """Print the fit; returns the problems (empty: usable)."""
    b = fit.best
    print(f"jadrc identify: {args.data}: {t.size} samples, dt = {fit.dt:g} s, input moves from "
          f"{b.u0:g}")
    for kind, m in sorted(fit.candidates.items(), key=lambda kv: kv[1].bic):
        mark = "->" if m is b else "  "
        print(f"  {mark} {kind:6s} {m.describe():42s} fit {m.fit_fraction:6.1%}  "
              f"residual {m.residual_ratio:.2f} x noise  BIC {m.bic:.1f}")
    print(f"  chosen: {b.kind} (lowest BIC; {fit.criterion})")
    sd = b.std
    parts = [f"K = {b.K:.6g} +- {sd.get('K', math.nan):.2g}"]
    for i, tv in enumerate(b.tau):
        key = f"tau.{i + 1}"
        parts.append(f"T{i + 1 if len(b.tau) > 1 else ''} = {tv:.6g} +- "
                     f"{sd.get(key, sd.get('tau.1', math.nan)):.2g}")
    parts.append(f"L = {b.dead_time:.6g} +- {sd.get('dead_time', math.nan):.2g}")
    print("  " + ", ".join(parts) + "  (standard errors)")
    for w in b.warnings():
        print(f"jadrc: warning: {w}", file=sys.stderr)
    problems = b.problems(args.min_fit)
    if problems:
        print(f"jadrc: WARNING: POOR FIT: {'; '.join(problems)}.  b0 and the suggestion below "
              "are not trustworthy.  Check the data (the input moves, y responds, the record "
              "starts at rest and is long enough to settle), or pass --accept to use it anyway.",
              file=sys.stderr)
    return problems


def fit_result(data, fit, problems) -> dict:
    """The JSON-ready ``identify.json`` of a fit: the chosen model, every candidate, the
    criterion and the fit's problems and warnings."""
    b = fit.best
    return {"data": str(data), **b.as_dict(), "dt": fit.dt, "criterion": fit.criterion,
            "candidates": {k: m.as_dict() for k, m in fit.candidates.items()},
            "poor_fit": bool(problems), "problems": problems, "warnings": b.warnings()}


def run(args) -> int:
    from ..analysis.process_id import suggest_tuning

    check_args(args)
    out = OutDir(args.out, "identify") if args.out else None
    t, u, y, fit = fit_record(args)
    problems = report(args, t, fit)
    b = fit.best
    order = args.order if args.order is not None else b.adrc_order()
    values, block = suggest_tuning(b, order, args.settling_time, args.wo_ratio, dt=fit.dt)
    if b.kind.startswith("pt"):
        print(f"  b0 = K / T^{order} = {values['b0']:.6g}")
    else:
        print(f"  b0 = {values['b0']:.6g} (order-{order} LADRC of the {b.kind} model)")
    print("suggested spec table:\n" + block)
    accept = args.accept_poor_fit or args.accept
    if problems and not accept:
        print("jadrc: error: poor fit: nothing written; exit 4", file=sys.stderr)
        return EXIT_FAILED
    if out is not None:
        from ..analysis.identify import write_identify

        res = {**fit_result(args.data, fit, problems), "order": order, "b0": values["b0"],
               "T": b.tau[0], "L": b.dead_time,
               **{k: v for k, v in values.items() if k not in ("order", "b0")}}
        write_identify(out.path, t, u, y, fit, res, block, figures=not args.no_figures)
        out.finish()
        print(f"wrote {args.out}/")
    return 0

"""``jadrc identify``."""

from __future__ import annotations

import math
import sys

from ._common import EXIT_FAILED, OutDir


def run(args) -> int:
    from ..analysis.identify import (
        identify_step,
        load_step_csv,
        model_dict,
        suggest_controller,
        write_identify,
    )

    if not 0.0 <= args.min_fit < 1.0:
        raise ValueError(f"--min-fit must be in [0, 1), got {args.min_fit}")
    if args.order < 1:
        raise ValueError(f"--order must be an integer >= 1, got {args.order}")
    if args.settling_time is not None and not (args.settling_time > 0
                                               and math.isfinite(args.settling_time)):
        raise ValueError(f"--settling-time must be a positive time in seconds, got "
                         f"{args.settling_time}")
    if not (args.wo_ratio > 1 and math.isfinite(args.wo_ratio)):
        raise ValueError(f"--wo-ratio must be > 1 (the usual range is 3 to 10), got "
                         f"{args.wo_ratio}")
    out = OutDir(args.out, "identify") if args.out else None
    t, u, y = load_step_csv(args.data)
    model = identify_step(t, u, y, args.order, delay=not args.no_delay)
    print(f"jadrc identify: {args.data}: {t.size} samples, step of {model.step_size:g} at "
          f"t = {model.step_time:g}")
    print(f"  model  K exp(-L s) / (T s + 1)^{model.order}:  K = {model.gain:.6g}, "
          f"T = {model.time_constant:.6g}, L = {model.delay:.6g}  (fit {model.fit_fraction:.1%},"
          f" rms residual {model.rms_residual:.3g})")
    print(f"  b0 = K / T^{model.order} = {model.b0:.6g}")
    poor = model.fit_fraction < args.min_fit
    if poor:
        print(f"jadrc: WARNING: POOR FIT: the model explains {model.fit_fraction:.1%} of the "
              f"response (--min-fit {args.min_fit:.0%}); b0 and the suggestion below are not "
              "trustworthy.  Check the data (a clean step in u, y responding, little noise), "
              "the --order, or pass --accept-poor-fit to use it anyway.", file=sys.stderr)
    values, block = suggest_controller(model, args.settling_time, args.wo_ratio)
    print("suggested spec table:\n" + block)
    if poor and not args.accept_poor_fit:
        print("jadrc: error: poor fit: nothing written; exit 4", file=sys.stderr)
        return EXIT_FAILED
    if out is not None:
        write_identify(out.path, t, y, model,
                       {**model_dict(model, args.data), **values, "poor_fit": poor}, block,
                       figures=not args.no_figures)
        out.finish()
        print(f"wrote {args.out}/")
    return 0

"""``jadrc identify``."""

from __future__ import annotations


def run(args) -> int:
    from ..analysis.identify import (
        identify_step,
        load_step_csv,
        model_dict,
        suggest_controller,
        write_identify,
    )

    t, u, y = load_step_csv(args.data)
    model = identify_step(t, u, y, args.order, delay=not args.no_delay)
    print(f"jadrc identify: {args.data}: {t.size} samples, step of {model.step_size:g} at "
          f"t = {model.step_time:g}")
    print(f"  model  K exp(-L s) / (T s + 1)^{model.order}:  K = {model.gain:.6g}, "
          f"T = {model.time_constant:.6g}, L = {model.delay:.6g}  (fit {model.fit_fraction:.1%},"
          f" rms residual {model.rms_residual:.3g})")
    print(f"  b0 = K / T^{model.order} = {model.b0:.6g}")
    values, block = suggest_controller(model, args.settling_time, args.wo_ratio)
    print("suggested spec table:\n" + block)
    if args.out:
        write_identify(args.out, t, y, model, {**model_dict(model, args.data), **values}, block,
                       figures=not args.no_figures)
        print(f"wrote {args.out}/")
    return 0

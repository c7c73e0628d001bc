"""``jadrc export``."""

from __future__ import annotations


def run(args) -> int:
    from ..export import describe, load_controller, write_export

    ctrl, tuning, source = load_controller(args.source, args.point)
    d = describe(ctrl, tuning=tuning, source=source)
    paths = write_export(d, args.format, args.out, precision=args.precision, prefix=args.prefix)
    what = (f"order-{d['order']} LADRC ({d['form']}, {d['discretization']})"
            if d["type"] == "ladrc" else f"PID ({d['anti_windup']})")
    print(f"jadrc export: {what}, dt = {d['dt']:g} s, from {source}")
    for p in paths:
        print(f"  wrote {p}")
    return 0

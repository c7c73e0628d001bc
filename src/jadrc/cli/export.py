"""``jadrc export``."""

from __future__ import annotations

import sys


def run(args) -> int:
    from ..export import describe, load_checked, write_export
    from ._common import EXIT_FAILED

    ctrl, tuning, source, checks = load_checked(args.source, args.point)
    d = describe(ctrl, tuning=tuning, source=source)
    if checks["unsafe"] and not args.force:
        print(f"jadrc export: error: refused, unsafe to deploy: {'; '.join(checks['unsafe'])} "
              f"({source}); nothing written.  --force writes it anyway, with these reasons in "
              "its header; exit 4", file=sys.stderr)
        return EXIT_FAILED
    d["checks"] = checks
    paths = write_export(d, args.format, args.out, precision=args.precision, prefix=args.prefix)
    what = _what(d)
    print(f"jadrc export: {what}, dt = {d['dt']:g} s, from {source}")
    print(f"  {checks['loop']}")
    if checks["unsafe"]:
        print(f"jadrc export: warning: written with --force although unsafe: "
              f"{'; '.join(checks['unsafe'])}", file=sys.stderr)
    for p in paths:
        print(f"  wrote {p}")
    return 0


def _what(d: dict) -> str:
    if d["type"] == "ladrc":
        return f"order-{d['order']} LADRC ({d['form']}, {d['discretization']})"
    if d["type"] == "pid":
        return f"PID ({d['anti_windup']})"
    orders = ", ".join(str(lp["order"]) for lp in d["loops"])
    out = (f"DDC of {d['n_loops']} loops (orders {orders}, pairing {d['pairing']})"
           if d["base"] == "ddc" else f"order-{orders} LADRC")
    if d["type"] == "scheduled":
        sch = d["schedule"]
        out += (f", scheduled: {', '.join(sch['scheduled'])} at "
                f"{len(sch['loops'][0]['knots'])} knots of the {sch['variable']}")
    return out

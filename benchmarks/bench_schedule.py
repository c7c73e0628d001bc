"""Gain scheduling against the best fixed gains: the scheduled CSTR DDC against the fixed-gain
DDC tuned on the same scenarios, objective and Ms at every operating point (printed, not
asserted).

    python benchmarks/bench_schedule.py [--knots 3] [--iterations 30] [--json PATH]

Both are tuned by ``jadrc.tune.autotune`` with its defaults (global stage, polish, SLSQP; the
baselines on) on ``tuning/cstr_scheduled.toml``'s objective: the three setpoint scenarios
across the operating range with measurement noise, the weighted IAE plus the noise-induced
control variance, ``[tune.robustness] ms = 2`` at each scenario's operating point. Fixed: the
spec without its ``[controller.schedule]``, tuning each loop's wc and wo (4 parameters).
Scheduled: each loop's wc and wo at ``--knots`` knots (3: the spec's; 5: two more, midway),
4 x knots parameters. The schedule starts flat at the fixed answer; both objectives are the
raw sums of the scenarios' terms (``normalize = "none"``), so that they compare. Reported per
variant: the objective, the Ms (the worst of the scaled multivariable peak and every loop's)
at each operating point with the schedule frozen there, simulations and wall seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def spec_data(knots: int | None):
    """The spec's data: ``knots`` None for the fixed-gain variant."""
    data = tomllib.loads((ROOT / "tuning" / "cstr_scheduled.toml").read_text())
    if knots is None:
        del data["controller"]["schedule"]
        data["tune"]["params"] = ["wc.1", "wc.2", "wo.1", "wo.2"]
        data["tune"]["bounds"] = {f"{n}.{loop}": data["tune"]["bounds"][f"{n}.{loop}.1"]
                                  for n in ("wc", "wo") for loop in (1, 2)}
        return data
    sch = data["controller"]["schedule"]
    if knots != len(sch["knots"][0]):
        if knots != 5:
            raise SystemExit("--knots: 3 (the spec's) or 5")
        for row in range(2):
            k = sch["knots"][row]
            sch["knots"][row] = [k[0], (k[0] + k[1]) / 2, k[1], (k[1] + k[2]) / 2, k[2]]
            for name in ("wc", "wo"):
                sch[name][row] = [sch[name][row][0]] * 5
    data["tune"]["params"] = [f"{n}.{loop}.{k + 1}" for n in ("wc", "wo") for loop in (1, 2)
                              for k in range(knots)]
    b = data["tune"]["bounds"]
    data["tune"]["bounds"] = {p: b[p.rsplit(".", 1)[0] + ".1"] for p in data["tune"]["params"]}
    return data


def warm(data, fixed_params):
    """The scheduled spec started flat at the fixed-gain answer (its hand baseline too)."""
    sch = data["controller"]["schedule"]
    for name in ("wc", "wo"):
        for loop in (1, 2):
            sch[name][loop - 1] = [fixed_params[f"{name}.{loop}"]] * len(sch["knots"][0])
    data["tune"]["baselines"] = {"hand": {p: fixed_params[p.rsplit(".", 1)[0]]
                                          for p in data["tune"]["params"]}}
    return data


def run(data, iterations):
    from jadrc.config.spec import parse_spec
    from jadrc.tune import autotune

    data["tune"]["iterations"] = iterations
    # raw sums of the scenarios' terms (no start divisors): the two variants' objectives then
    # compare whatever their starts
    data["tune"]["cost"]["normalize"] = "none"
    t0 = time.perf_counter()
    res = autotune(parse_spec(data), progress=False)
    return res, time.perf_counter() - t0


def describe(res):
    from jadrc.tune.robustness import RobustnessConstraints

    p = res.problem
    z = p.z_of(res.final["params"])
    rc = p.robustness if p.robustness is not None else RobustnessConstraints(p)
    ms = [m["ms"] for m in rc.measures(z)]
    scen = res.final.get("scenarios", {})
    return {"objective": res.final["cost"], "simulations": res.simulations,
            "ms_at_operating_points": dict(zip([str(r) for r, _ in rc.plants], ms)),
            "scenarios": {k: v.get("tracking") for k, v in scen.items()},
            "params": res.final["params"], "adopted_from": res.final.get("adopted_from")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--knots", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    import jax

    print(f"jax {jax.__version__}, {jax.devices()}")
    fixed, wall_f = run(spec_data(None), a.iterations)
    # the schedule starts flat at the fixed answer (an engineer's order: the best fixed gains,
    # then a schedule around them)
    sched, wall_s = run(warm(spec_data(a.knots), fixed.final["params"]), a.iterations)
    out = {}
    for name, res, wall in (("fixed", fixed, wall_f), (f"scheduled ({a.knots} knots)", sched,
                                                        wall_s)):
        d = describe(res)
        d["wall_s"] = wall
        out[name] = d
        print(f"\n{name}: {len(res.names)} parameters; objective {d['objective']:.6g} in "
              f"{d['simulations']} simulations, {wall:.1f} s"
              + (f" (the baseline {d['adopted_from']} was adopted)" if d["adopted_from"] else ""))
        for r, ms in d["ms_at_operating_points"].items():
            print(f"  Ms at r = {r}: {ms:.3f}")
        print("  " + ", ".join(f"{n}={v:.4g}" for n, v in d["params"].items()))
    f, s = out["fixed"]["objective"], out[f"scheduled ({a.knots} knots)"]["objective"]
    print(f"\nscheduled / fixed objective: {s / f:.4f} ({'lower' if s < f else 'NOT lower'})")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Gain scheduling against the best fixed gains: the scheduled CSTR DDC against the fixed-gain
DDC tuned on the same scenarios, objective and Ms at every operating point (printed, not
asserted).

    python benchmarks/bench_schedule.py [--knots 3] [--iterations 30] [--json PATH]

Both are tuned by ``jadrc.tune.autotune`` with its defaults (global stage, polish, SLSQP; the
baselines on) on ``tuning/cstr_scheduled.toml``'s objective: the three setpoint scenarios
across the operating range, the summed start-normalized IAE, ``[tune.robustness] ms = 2`` at
each scenario's operating point. Fixed: the spec without its ``[controller.schedule]``, tuning
each loop's wc and wo (4 parameters). Scheduled: each loop's wc and wo at ``--knots`` knots
(3: the spec's; 5: two more, midway), 4 x knots parameters. Both start from the same gains
(the schedule flat), so their objectives are normalized by the same divisors and compare.
Reported per variant: the objective, every scenario's IAE per loop, the Ms (the worst of the
scaled multivariable peak and every loop's) at each operating point with the schedule frozen
there, simulations and wall seconds.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def spec_data(knots: int | None):
    """The spec's data: ``knots`` None for the fixed-gain variant."""
    data = tomllib.loads((ROOT / "tuning" / "cstr_scheduled.toml").read_text())
    data = copy.deepcopy(data)
    if knots is None:
        del data["controller"]["schedule"]
        data["tune"]["params"] = ["wc.1", "wc.2", "wo.1", "wo.2"]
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
    return data


def run(data, iterations):
    from jadrc.config.spec import parse_spec
    from jadrc.tune import autotune

    data["tune"]["iterations"] = iterations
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
    sched, wall_s = run(spec_data(a.knots), a.iterations)
    # the same start (the schedule starts flat at the fixed gains): the same divisors T_s
    np.testing.assert_allclose(sched.problem.tracking_scale(), fixed.problem.tracking_scale(),
                               rtol=1e-6)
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

"""Wall time of ``autotune`` on the embedded default spec without its robustness constraint,
with it (``ms = 2``, which does not bind at the answer) and with a binding ``phase_margin``
instead, by L-BFGS on the exact penalty and by SLSQP with the constraints as constraints, in
the same process; prints the tunings, their robustness and the ratios against the unconstrained
L-BFGS run (issue 16 asks for <= 1.5x).

    python benchmarks/bench_robust_constraint.py [--pm 45] [--no-baselines]
"""

from __future__ import annotations

import argparse
import time
import tomllib

from jadrc.config.spec import default_spec_text, parse_spec
from jadrc.tune import autotune


def run(data, baselines):
    spec = parse_spec(data)
    t0 = time.perf_counter()
    res = autotune(spec, baselines=baselines)
    wall = time.perf_counter() - t0
    r = res.final["robustness"]
    met = {k: v["met"] for k, v in res.final.get("constraints", {}).items()}
    print(f"  final {res.final['params']}: objective {res.final['cost']:.7g}, tracking "
          f"{res.final['tracking']:.5g}, noise {res.final['noise']:.4g}; Ms {r['ms']:.3f}, PM "
          f"{r['phase_margin']:.2f} deg, DM {r['delay_margin']:.4f} s; constraints met {met}; "
          f"{len(res.history)} iterations, {res.simulations} simulations, {wall:.1f} s",
          flush=True)
    return wall, res.simulations


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pm", type=float, default=45.0)
    ap.add_argument("--no-baselines", action="store_true")
    a = ap.parse_args()
    base = tomllib.loads(default_spec_text())

    def variant(robustness, optimizer):
        t = {k: v for k, v in base["tune"].items() if k != "robustness"}
        t["optimizer"] = optimizer
        if robustness:
            t["robustness"] = robustness
        return dict(base, tune=t)

    cases = [("unconstrained, lbfgs", None, "lbfgs"),
             (f"the default spec ({base['tune'].get('robustness')}), lbfgs",
              base["tune"].get("robustness"), "lbfgs"),
             (f"phase_margin >= {a.pm:g} deg, lbfgs (exact penalty)",
              {"phase_margin": a.pm}, "lbfgs"),
             (f"phase_margin >= {a.pm:g} deg, slsqp (constraints)", {"phase_margin": a.pm},
              "slsqp"),
             ("unconstrained, slsqp", None, "slsqp")]
    out = []
    for name, rob, opt in cases:
        print(f"{name}:", flush=True)
        out.append((name, *run(variant(rob, opt), not a.no_baselines)))
    w0, s0 = out[0][1], out[0][2]
    for name, w, s in out[1:]:
        print(f"ratio against the unconstrained lbfgs run: {name}: wall {w / w0:.2f}x, "
              f"simulations {s / s0:.2f}x")


if __name__ == "__main__":
    main()

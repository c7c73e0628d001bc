"""Wall time of ``autotune`` on the embedded default spec without its robustness constraint,
with it (``ms = 2``) and with ``phase_margin`` instead, in the same process; prints the
tunings, their robustness and the ratios (issue 16 asks for <= 1.5x).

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
    print(f"  final {res.final['params']}: objective {res.final['cost']:.6g}, tracking "
          f"{res.final['tracking']:.5g}, noise {res.final['noise']:.4g}; Ms {r['ms']:.3f}, PM "
          f"{r['phase_margin']:.2f} deg, DM {r['delay_margin']:.4f} s; {res.simulations} sims, "
          f"{wall:.1f} s; constraints {res.final.get('constraints', {})}")
    return wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pm", type=float, default=45.0)
    ap.add_argument("--no-baselines", action="store_true")
    a = ap.parse_args()
    base = tomllib.loads(default_spec_text())
    free = dict(base, tune={k: v for k, v in base["tune"].items() if k != "robustness"})
    print("unconstrained (the default spec without its [tune.robustness]):")
    t_free = run(free, not a.no_baselines)
    print(f"the default spec ({base['tune'].get('robustness')}):")
    t_def = run(base, not a.no_baselines)
    cons = dict(base, tune=dict(base["tune"], robustness={"phase_margin": a.pm}))
    print(f"phase_margin >= {a.pm:g} deg:")
    t_cons = run(cons, not a.no_baselines)
    print(f"wall time ratio, default constraint / unconstrained: {t_def / t_free:.2f}")
    print(f"wall time ratio, phase margin / unconstrained: {t_cons / t_free:.2f}")


if __name__ == "__main__":
    main()

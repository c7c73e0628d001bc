"""SIMC PI/PID vs tuned ADRC vs tuned PID on process models from lag- to delay-dominant, at
equal robustness (issue 16's acceptance benchmark).

For each process ``plant`` (type ``process``, sampled at ``dt``) this

1. computes Skogestad's SIMC PI/PID (tau_c = theta, half rule incl. dt/2) and its Ms;
2. tunes an order-1 LADRC (``wc``, ``wo``, ``b0``; the ESO fed the control delayed by the model's
   whole-sample dead time) by the default tuner (``--optimizer slsqp`` or ``lbfgs``: that
   optimizer alone, ``--iterations`` and ``--starts``) on
   the IAE of one scenario holding a setpoint step at t = 0
   and a unit load step at the plant input at t = T/2, under ``[tune.robustness] ms`` = the SIMC
   controller's Ms (so the ADRC is never allowed to be less robust than the rule it is compared
   with), and a PID by the same objective and constraint, started at SIMC;
3. re-simulates each controller on the setpoint step alone and the load step alone (IAE of each)
   and prints Ms, gain and phase margin, the noise gain peak |C S|, the tuner's wall time and
   simulation count.

    python benchmarks/bench_robust_tuning.py [--only NAME] [--iterations 30] [--starts 2]
                                             [--optimizer auto|slsqp|lbfgs] [--grid 24]

It also prints the best feasible point of a dense log grid over the same box (the batched
engine), and the tuner's objective against it.
"""

from __future__ import annotations

import argparse
import time
import tomllib

import numpy as np

from jadrc import signals
from jadrc.config.spec import parse_spec
from jadrc.plants import ProcessPlant
from jadrc.sim import simulate
from jadrc.tune import autotune
from jadrc.tune.pid_reference import simc

#: name -> (plant keys, dt, t_final): lag-dominant to delay-dominant, a lag chain, an RHP zero
MODELS = {
    "lag_dominant": ({"K": 1.0, "tau": [10.0], "dead_time": 1.0}, 0.1, 80.0),
    "balanced": ({"K": 1.0, "tau": [1.0], "dead_time": 1.0}, 0.05, 40.0),
    "delay_dominant": ({"K": 1.0, "tau": [1.0], "dead_time": 5.0}, 0.1, 120.0),
    "lag_chain": ({"K": 1.0, "tau": [1.0, 1.0, 1.0, 1.0]}, 0.05, 60.0),
    "rhp_zero": ({"K": 1.0, "tau": [1.0, 1.0, 1.0], "tz": -2.0}, 0.05, 80.0),
    "sopdt": ({"K": 1.0, "tau": [10.0, 2.0], "dead_time": 1.5}, 0.1, 120.0),
}


def _toml(d):
    out = []
    for k, v in d.items():
        if isinstance(v, list):
            out.append(f"{k} = [{', '.join(repr(float(x)) for x in v)}]")
        else:
            out.append(f"{k} = {float(v)!r}")
    return "\n".join(out)


def _named(optimizer, iterations, starts):
    """The [tune] keys of a named optimizer; the default tuner ("auto") names none."""
    if optimizer == "auto":
        return ""
    return f'optimizer = "{optimizer}"\niterations = {iterations}\nmulti_start = {starts}'


def dense_grid(spec, n):
    """The best feasible point of an ``n``-per-axis log grid over the tuner's box (the batched
    engine, in blocks; the exact Ms analysed in order of cost until the first feasible one):
    ``(objective, params, seconds)``."""
    from jadrc.tune import Problem

    t0 = time.perf_counter()
    p = Problem(spec)
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(p.lo, p.hi)]
    Z = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(axes))
    B = 512
    J = np.concatenate([p.value_batch_unpenalized(Z[i:i + B])[0] if len(Z[i:i + B]) == B else
                        p.value_batch_unpenalized(np.concatenate(
                            [Z[i:i + B], np.repeat(Z[-1:], B - len(Z[i:i + B]), 0)]))[0][
                            :len(Z[i:i + B])] for i in range(0, len(Z), B)])
    for i in np.argsort(J):
        pen, viol, _ = p.robustness.penalty(Z[i])
        if np.max(viol) <= p.robustness.tolerance:
            return float(J[i] + pen), p.params(Z[i]), time.perf_counter() - t0
    return float("nan"), {}, time.perf_counter() - t0


def spec_text(plant, dt, t_final, ms, iterations, starts, optimizer="auto"):
    p = ProcessPlant(**plant, dt=dt)
    rule = simc(p, dt)
    tau1 = rule["tau1"] or 10.0
    b0 = plant["K"] / tau1
    delay = round(plant.get("dead_time", 0.0) / dt) * dt
    wc0 = 0.5 / rule["theta"]
    return f"""
[plant]
type = "process"
{_toml(plant)}

[controller]
order = 1
b0 = {b0!r}
wc = {wc0!r}
wo = {4 * wc0!r}
dt = {dt!r}
input_delay = {delay!r}

[scenario]
t_final = {t_final!r}
reference = {{ type = "step", t0 = 0.0 }}
disturbance = {{ type = "step", t0 = {t_final / 2!r}, amplitude = 1.0 }}

[tune]
params = ["wc", "wo", "b0"]
{_named(optimizer, iterations, starts)}

[tune.bounds]
wc = [{wc0 / 30!r}, {wc0 * 30!r}]
wo = [{wc0 / 30!r}, {min(wc0 * 300, 2.0 / dt)!r}]
b0 = [{b0 / 30!r}, {b0 * 30!r}]

[tune.cost]
tracking = "iae"

[tune.robustness]
ms = {ms!r}

[tune.baselines]
rule_k = []
random_search = false
nelder_mead = false
""", rule


def split_iae(spec, ctrl, t_final):
    """IAE of the setpoint step alone and of the load step alone (same controller)."""
    kw = {k: v for k, v in spec.sim_kwargs.items() if k not in ("reference", "disturbance")}
    sp = simulate(spec.plant, ctrl, **dict(kw, reference=signals.Step(0.0)),
                  save="metrics").metrics
    ld = simulate(spec.plant, ctrl, **dict(kw, reference=0.0,
                                           disturbance=signals.Step(0.0, 1.0)),
                  save="metrics").metrics
    return float(sp.iae[0]), float(ld.iae[0])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default=None)
    ap.add_argument("--iterations", type=int, default=30)
    ap.add_argument("--starts", type=int, default=2)
    ap.add_argument("--optimizer", default="auto",
                    help="auto (the default tuner: no optimizer keys in the spec), slsqp, lbfgs")
    ap.add_argument("--grid", type=int, default=24, help="points per axis of the dense grid "
                    "(0: none)")
    a = ap.parse_args()
    summary = []
    rows = []
    for name, (plant, dt, t_final) in MODELS.items():
        if a.only and name != a.only:
            continue
        p = ProcessPlant(**plant, dt=dt)
        from jadrc.analysis import robustness_report
        from jadrc.control import PID

        rule = simc(p, dt)
        pid = PID(kp=rule["kp"], ki=rule["ki"], kd=rule["kd"], dt=dt)
        ms_simc = robustness_report(pid, p)["ms"]
        text, _ = spec_text(plant, dt, t_final, round(ms_simc, 4), a.iterations, a.starts,
                            a.optimizer)
        spec = parse_spec(tomllib.loads(text), f"<{name}>")
        t0 = time.perf_counter()
        res = autotune(spec)
        wall = time.perf_counter() - t0
        pp = res.reference_problem
        entries = [("ADRC (tuned)", res.final, None)]
        for k in ("simc_pid", "tuned_pid"):
            if k in res.references:
                entries.append((k, res.references[k], pp))
        print(f"\n## {name}: {plant}, dt = {dt} s, SIMC {rule['form']} (theta = "
              f"{rule['theta']:.3g} s), Ms bound = SIMC's Ms = {ms_simc:.3f}; autotune "
              f"{wall:.1f} s ({res.simulations} ADRC simulations)")
        if a.grid:
            Jg, pg, tg = dense_grid(spec, a.grid)
            gap = res.final["cost"] / Jg - 1
            print(f"dense grid {a.grid}^3: best feasible objective {Jg:.5g} at "
                  + ", ".join(f"{k}={v:.4g}" for k, v in pg.items())
                  + f" ({tg:.1f} s); tuned {res.final['cost']:.5g}: {100 * gap:+.2f} % "
                  f"({'within' if gap <= 0.01 else 'NOT within'} 1 %)")
            summary.append((name, wall, res.final["cost"], Jg))
        print("| controller | params | IAE setpoint | IAE load | objective | Ms | GM | PM (deg) "
              "| noise gain |CS| | constraint met | sims |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        from jadrc.tune import Problem

        prob = Problem(spec)
        for label, e, prob_e in entries:
            P = prob_e if prob_e is not None else prob
            ctrl = P.controller(np.exp(np.asarray(P.z_of(e["params"]))))
            isp, ild = split_iae(spec, ctrl, t_final)
            r = e["robustness"]
            met = e.get("constraints", {}).get("ms", {}).get("met")
            params = ", ".join(f"{k}={v:.4g}" for k, v in e["params"].items())
            print(f"| {label} | {params} | {isp:.4g} | {ild:.4g} | {e['cost']:.5g} | "
                  f"{r['ms']:.3f} | {r['gain_margin'] or float('inf'):.3g} | "
                  f"{r['phase_margin'] or float('nan'):.3g} | {r['noise_gain']:.3g} | {met} | "
                  f"{e.get('simulations', res.simulations)} |")
            rows.append((name, label, isp, ild, r["ms"]))
    if summary:
        print("\ntuner against the dense grid:")
        for name, wall, J, Jg in summary:
            print(f"  {name}: {wall:.1f} s, objective {J:.5g} vs grid {Jg:.5g} "
                  f"({100 * (J / Jg - 1):+.2f} %)")
    print("\nsummary (IAE setpoint + load per controller):")
    for name in dict.fromkeys(r[0] for r in rows):
        cells = [f"{lab}: {isp + ild:.4g} (Ms {ms:.2f})" for n, lab, isp, ild, ms in rows
                 if n == name]
        print(f"  {name}: " + "; ".join(cells))


if __name__ == "__main__":
    main()

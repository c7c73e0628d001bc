"""Step test -> identify -> autotune --from-step, judged on the TRUE process.

For five process types from the PID-tuning literature (FOPDT with a small and a large dead
time, SOPDT, integrating, non-minimum-phase) and measurement noise at 1 % and 5 % of the
response, a step test with a non-ideal input (a 1 s ramp, a second step, actuator jitter) is
simulated by scipy (independent of jadrc), identified (model chosen by BIC), and tuned by the
spec `jadrc autotune --from-step` writes (Ms <= 1.7 on a robust batch over the model's
uncertainty).  Printed per case: the chosen model and K, T, L against the truth, and the
closed-loop Ms, gain and phase margin of the tuned controller with the TRUE process (the
acceptance: Ms within the bound + 10 %, i.e. <= 1.87), and the IAE of the setpoint and load
steps on the true process against Skogestad's SIMC PI/PID of the identified model.

    python benchmarks/bench_from_step.py [--quick] [PROCESS ...]
        (--quick: 1 % noise only, 10 iterations; --noise=0.05: one noise level;
         --optimizer=lbfgs: another optimizer than the generated spec's; PROCESS: some of
         the names below)
"""

import sys
import time
import tomllib

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy import signal  # noqa: E402

import jadrc  # noqa: E402
from jadrc.analysis.process_id import identify_process  # noqa: E402
from jadrc.analysis.robustness import robustness_report  # noqa: E402
from jadrc.config.spec import parse_spec  # noqa: E402
from jadrc.plants import ProcessPlant  # noqa: E402
from jadrc.tune import Problem, autotune  # noqa: E402
from jadrc.tune.from_step import spec_from_fit  # noqa: E402
from jadrc.tune.pid_reference import reference_pid, simc  # noqa: E402

DT = 0.1
MS = 1.7
# name: (K, tau, tz, dead_time, integrating)
TRUTH = {
    "fopdt_small_delay": (2.0, [10.0], 0.0, 1.0, False),
    "fopdt_large_delay": (2.0, [5.0], 0.0, 8.0, False),
    "sopdt": (1.0, [10.0, 4.0], 0.0, 2.0, False),
    "integrating": (0.1, [3.0], 0.0, 2.0, True),
    "nonminimum_phase": (1.0, [10.0, 5.0], -3.0, 1.0, False),
}


def tf_of(K, tau, tz, integrating):
    num = np.array([K * tz, K]) if tz else np.array([K])
    den = np.array([1.0])
    for T in tau:
        den = np.polymul(den, [T, 1.0])
    if integrating:
        den = np.polymul(den, [1.0, 0.0])
    return num, den


def record(name, noise, seed=0):
    K, tau, tz, L, integ = TRUTH[name]
    rng = np.random.default_rng(seed)
    t = np.arange(0, 120 if not integ else 60, DT)
    u = 0.5 + np.clip((t - 5) / 1.0, 0, 1) + np.where(t >= 0.6 * t[-1], 0.3, 0.0)
    u = u + 0.002 * rng.standard_normal(t.size)
    fine = 20
    tf = np.arange(0, t[-1] + DT / 2, DT / fine)
    k = np.floor((tf - L) / DT + 1e-9).astype(int)
    uf = np.where(k >= 0, u[np.clip(k, 0, u.size - 1)], u[0]) - u[0]
    _, yf, _ = signal.lsim(tf_of(K, tau, tz, integ), uf, tf)
    y = yf[::fine][: t.size]
    return t, u, 3.0 + y + noise * np.ptp(y) * rng.standard_normal(t.size)


def main():
    quick = "--quick" in sys.argv
    noises = [0.01] if quick else [0.01, 0.05]
    for a in sys.argv[1:]:
        if a.startswith("--noise="):  # e.g. --noise=0.05: one noise level
            noises = [float(a.split("=", 1)[1])]
    optimizer = next((a.split("=", 1)[1] for a in sys.argv[1:]
                      if a.startswith("--optimizer=")), None)
    print(f"{'process':18s} {'noise':>5s} {'model':6s} {'K (true)':>14s} {'T1 (true)':>14s} "
          f"{'L (true)':>12s} | {'Ms true':>7s} {'GM':>5s} {'PM':>5s} | {'IAE adrc':>8s} "
          f"{'IAE simc':>8s} | {'s':>5s}")
    names = [a for a in sys.argv[1:] if not a.startswith("--")] or list(TRUTH)
    for name, (K, tau, tz, L, integ) in TRUTH.items():
        if name not in names:
            continue
        for noise in noises:
            t0 = time.time()
            t, u, y = record(name, noise)
            fit = identify_process(t, u, y)
            m = fit.best
            text = spec_from_fit(fit, name, ms=MS, iterations=10 if quick else 30)
            data = tomllib.loads(text)
            if optimizer:
                data["tune"]["optimizer"] = optimizer
            spec = parse_spec(data, name, tables=("tune",))
            res = autotune(spec, baselines=False, progress=False)
            problem = Problem(spec)
            ctrl = problem.controller(np.exp(np.asarray(problem.z_of(res.final["params"]))))
            true = ProcessPlant(K=K, tau=tau, tz=tz, dead_time=L, integrating=integ, dt=DT)
            rt = robustness_report(ctrl, true)
            kw = dict(spec.sim_kwargs)
            kw.pop("noise", None)
            iae = float(jadrc.simulate(true, ctrl, **kw).metrics.iae[0])
            gains = simc(spec.plant, DT)
            pid = reference_pid(spec, gains)
            iae_pid = float(jadrc.simulate(true, pid, **kw).metrics.iae[0])
            gm = rt.get("gain_margin") or float("nan")
            pm = rt.get("phase_margin") or float("nan")
            print(f"{name:18s} {noise:5.0%} {m.kind:6s} {m.K:6.3f} ({K:5.2f}) "
                  f"{m.tau[0]:6.2f} ({tau[0]:5.1f}) {m.dead_time:5.2f} ({L:4.1f}) | "
                  f"{rt['ms']:7.3f} {gm:5.2f} {pm:5.1f} | {iae:8.3f} {iae_pid:8.3f} | "
                  f"{time.time() - t0:5.0f}", flush=True)


if __name__ == "__main__":
    main()

"""Where gradients pay: simulations and wall time to come within 1 % of the best objective any
method found, per tuning method and number of tuned parameters (printed, not asserted).

    python benchmarks/bench_tuning_scale.py [--problems default,wood_berry,wood_berry_b0,
                                            ogunnaike_ray,cstr_sched3,cstr_sched5]
                                            [--seeds 2] [--budget 300] [--cmaes-budget N]
                                            [--json PATH] [--plot PATH]

Problems (the objective without ``[tune.robustness]``, so that every method minimizes the same
function; the baselines off):

* ``default``: the embedded default spec (eq. 3.7, pulse, noise): wc, wo (2 parameters);
* ``wood_berry``: ``tuning/wood_berry.toml`` (DDC, 2 loops): wc and wo per loop (4);
* ``wood_berry_b0``: the same with both loops' b0 tuned too (6; loop 2's is negative: tuned in
  log |b0|);
* ``ogunnaike_ray``: ``tuning/ogunnaike_ray.toml`` (DDC, 3 loops, dead times): wc, wo and b0
  per loop (9);
* ``cstr_sched3``: ``tuning/cstr_scheduled.toml`` (gain-scheduled DDC, three scenarios): wc and
  wo at 3 knots per loop (12);
* ``cstr_sched5``: the same at 5 knots (two more, midway) with b0 scheduled too (30).

Methods: ``auto`` (the default tuner: global stage, batched polish, local stage), ``lbfgs``
(L-BFGS alone from the start), ``cmaes`` (the CMA-ES baseline, each generation one batch;
``--cmaes-budget`` evaluations, by default 100 per parameter and at least ``--budget``, so that
its evaluations to 1 % are measured where it gets there at all), ``nelder_mead`` and
``random`` (random search in the log box, one batch) with ``--budget`` evaluations; every
method's best after ``--budget`` evaluations is printed too (the fixed-budget comparison).
An evaluation is one point's cost (or cost and gradient) over the
plant batch and noise keys; simulations are evaluations x the problem's simulations per
evaluation, counted the way every jadrc baseline counts them.

Every evaluation is logged by wrapping the objective's evaluation methods (its compiled
programs are not changed): its time since the method's start, the evaluations so far and the
best cost so far. Each method first runs once with another seed, untimed and short (the
tuners' stages with 2 iterations, 30 gradient-free evaluations: the same programs), so that
the timed runs find their programs compiled: the benchmark turns on the command line's
persistent caches (compiled code and traced programs, :func:`jadrc.io.enable_cache`)
in a fresh temporary directory, as a user's second ``jadrc autotune`` finds them. Without them
every run compiles its programs again, on its clock (about 15 s per program at 12 parameters:
the default tuner compiles more programs than CMA-ES). Every method's clock starts before its
Problem is built (the objective's divisors, the loading of its programs and the L-BFGS step's
compilation, which host callbacks keep out of the cache, are on it); the warm-up's seconds
(the compilations) are printed beside. The wall times are then the methods' own. Reported
per problem and method: the median over the seeds (and the range) of the evaluations and
seconds to come within 1 % of the best cost any method reached on that problem, or "-" when a
run never did, and the best cost at the end. No result is asserted; the benchmark is not
tuned to any method.
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import shutil
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _problem_data(name):
    from jadrc.config.spec import default_spec_text

    if name == "default":
        data = tomllib.loads(default_spec_text())
    elif name == "ogunnaike_ray":
        data = tomllib.loads((ROOT / "tuning" / "ogunnaike_ray.toml").read_text())
    elif name in ("wood_berry", "wood_berry_b0"):
        data = tomllib.loads((ROOT / "tuning" / "wood_berry.toml").read_text())
    elif name in ("cstr_sched3", "cstr_sched5"):
        data = tomllib.loads((ROOT / "tuning" / "cstr_scheduled.toml").read_text())
        if name == "cstr_sched5":
            sch = data["controller"]["schedule"]
            for row in range(2):
                k = sch["knots"][row]
                sch["knots"][row] = [k[0], (k[0] + k[1]) / 2, k[1], (k[1] + k[2]) / 2, k[2]]
                for leaf in ("wc", "wo"):
                    sch[leaf][row] = [sch[leaf][row][0]] * 5
            sch["b0"] = [[data["controller"]["b0"][row]] * 5 for row in range(2)]
            data["tune"]["params"] = [f"{n}.{loop}.{k}" for n in ("wc", "wo", "b0")
                                      for loop in (1, 2) for k in range(1, 6)]
            b0 = data["controller"]["b0"]
            data["tune"]["bounds"] = {f"b0.{loop}.{k}": sorted([b0[loop - 1] * 4,
                                                               b0[loop - 1] / 4])
                                      for loop in (1, 2) for k in range(1, 6)}
    else:
        raise SystemExit(f"unknown problem {name!r}; known: default, wood_berry, wood_berry_b0, "
                         "ogunnaike_ray, cstr_sched3, cstr_sched5")
    data["tune"].pop("robustness", None)
    data["tune"].pop("optimizer", None)
    data["tune"]["baselines"] = {"rule_k": [], "random_search": False, "nelder_mead": False,
                                 "cmaes": False}
    if name == "wood_berry_b0":
        data["tune"]["params"] = [*data["tune"]["params"], "b0.1", "b0.2"]
        data["tune"]["bounds"]["b0.1"] = [0.2, 3.2]
        data["tune"]["bounds"]["b0.2"] = [-5.6, -0.35]
    return data


class Log:
    """Every evaluation of any Problem while active: (seconds, evaluations, best cost)."""

    def __init__(self):
        self.t0, self.n, self.best, self.rows = None, 0, np.inf, []

    def start(self):
        self.t0, self.n, self.best, self.rows = time.perf_counter(), 0, np.inf, []

    def add(self, costs):
        costs = np.atleast_1d(np.asarray(costs, dtype=float))
        for c in costs:
            self.n += 1
            if np.isfinite(c) and c < self.best:
                self.best = float(c)
            self.rows.append((time.perf_counter() - self.t0, self.n, self.best))


LOG = Log()


def _instrument():
    """Wrap the Problem's evaluation entry points (every method's evaluations pass one)."""
    from jadrc.tune.objective import Problem

    def wrap(name, costs_of):
        orig = getattr(Problem, name)

        def f(self, *a, **kw):
            out = orig(self, *a, **kw)
            LOG.add(costs_of(out, *a))
            return out

        setattr(Problem, name, f)

    # _values serves value and value_batch (n rows of the block are real)
    wrap("_values", lambda out, Z, n=None: out[0])
    wrap("_value_and_grad", lambda out, z: [out[0]])
    wrap("value_batch_unpenalized", lambda out, Z: out[0])
    wrap("value_and_grad_batch", lambda out, Z: out[0])
    wrap("value_and_grad_unpenalized", lambda out, z: [out[2]])


def run_method(method, name, seed, budget, warm_up=False):
    """One run; ``warm_up``: a short run that compiles the same programs (the same batch
    shapes: the tuner's stages with 2 iterations, a few gradient-free evaluations)."""
    from jadrc.config.spec import parse_spec
    from jadrc.tune import Problem, autotune
    from jadrc.tune import baselines as bl

    data = _problem_data(name)
    data["tune"]["seed"] = seed
    if method == "lbfgs":
        data["tune"]["optimizer"] = "lbfgs"
    if warm_up:
        data["tune"].update(iterations=2, polish_iterations=1)
        if method in ("cmaes", "nelder_mead"):
            budget = 30
    spec = parse_spec(data)
    if method in ("auto", "lbfgs"):
        LOG.start()  # autotune builds its Problem and computes the divisors on this clock
        res = autotune(spec, baselines=False, progress=False)
        return res.problem.sims_per_eval
    LOG.start()  # every method's clock starts here, before its Problem is built
    problem = Problem(spec)
    problem.tracking_scale()  # the objective's divisors (autotune computes them too)
    if method == "cmaes":
        bl._cmaes(problem, budget)
    elif method == "nelder_mead":
        bl._nelder_mead(problem, lambda z: problem.value(problem.project(z))[0], budget)
    elif method == "random":
        problem.value_batch(bl._random_points(problem, np.random.default_rng(seed), budget))
    else:
        raise ValueError(method)
    return problem.sims_per_eval


LABELS = {"auto": "default tuner (auto)", "lbfgs": "L-BFGS alone", "cmaes": "CMA-ES",
          "nelder_mead": "Nelder-Mead", "random": "random search"}
#: the methods left out above --gradient-free-max parameters
SMALL_ONLY = ("nelder_mead", "random")


def _to_within(rows, target):
    for t, n, best in rows:
        if best <= target:
            return n, t
    return None, None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", default="default,wood_berry,wood_berry_b0,ogunnaike_ray,"
                    "cstr_sched3,cstr_sched5")
    ap.add_argument("--methods", default="auto,lbfgs,cmaes,nelder_mead,random")
    ap.add_argument("--seeds", type=int, default=2, help="timed seeds per method (default 2)")
    ap.add_argument("--budget", type=int, default=300,
                    help="evaluations of nelder_mead and random, and the fixed budget at which "
                    "every method's best is compared (default 300)")
    ap.add_argument("--cmaes-budget", type=int, default=0,
                    help="evaluations of CMA-ES, the baseline of the issue's goals (default 0: "
                    "100 per parameter, at least --budget, so that its evaluations to 1 %% are "
                    "measured rather than cut off)")
    ap.add_argument("--gradient-free-max", type=int, default=9,
                    help="run nelder_mead and random only on problems of at most this many "
                    "parameters (default 9: there they end 150-200 %% above the best at "
                    "their budget, at 12 55-86 %% (measured once); on the scheduled CSTR "
                    "they would take the benchmark past 30 minutes)")
    ap.add_argument("--json", default=None, help="also write the traces as JSON here")
    ap.add_argument("--plot", default=None, help="also draw simulations to 1 %% against the "
                    "number of parameters (log-log, one line per method) here (PNG)")
    a = ap.parse_args(argv)
    import jax

    from jadrc.io import enable_cache

    cache = enable_cache(tempfile.mkdtemp(prefix="jadrc-bench-cache-"))  # empty at the start
    atexit.register(shutil.rmtree, cache, ignore_errors=True)

    _instrument()
    problems, methods = a.problems.split(","), a.methods.split(",")
    print(f"jax {jax.__version__}, {jax.devices()}, {os.cpu_count()} cores; budget "
          f"{a.budget} evaluations (CMA-ES: {a.cmaes_budget or '100 per parameter'}), "
          f"{a.seeds} timed seeds (a short warm-up run first, untimed); persistent caches in "
          f"{cache}")
    out = {}
    for name in problems:
        runs, warm = {}, {}
        n_par = len(_problem_data(name)["tune"]["params"])
        t_problem = time.perf_counter()
        jax.clear_caches()  # the last problem's compiled programs (LLVM's mappings run out)
        for m in methods:
            if m in SMALL_ONLY and n_par > a.gradient_free_max:
                continue
            budget = (a.cmaes_budget or max(a.budget, 100 * n_par)) if m == "cmaes" \
                else a.budget
            t_warm = time.perf_counter()
            run_method(m, name, 1000, budget, warm_up=True)  # compiles its programs
            warm[m] = time.perf_counter() - t_warm
            runs[m] = []
            for s in range(a.seeds):
                spe = run_method(m, name, s, budget)
                runs[m].append(list(LOG.rows))
        best = min(r[-1][2] for rs in runs.values() for r in rs if r)
        print(f"\n{name}: {n_par} parameters, {spe} simulations per evaluation; best cost "
              f"found {best:.6g}; to within 1 %: evaluations (simulations), seconds; "
              f"{time.perf_counter() - t_problem:.0f} s for the problem")
        print(f"  {'method':<12} {'evals to 1 %':>16} {'sims to 1 %':>12} {'s to 1 %':>14} "
              f"{'evals':>7} {'s at end':>9} {'best at end':>12} {f'best at {a.budget}':>12} "
              f"{'warm-up s':>9}")
        for m, rs in runs.items():
            hits = [_to_within(r, best * 1.01) for r in rs]
            ns = [h[0] for h in hits if h[0] is not None]
            ts = [h[1] for h in hits if h[1] is not None]
            ends = [r[-1][2] for r in rs]
            total = [r[-1][1] for r in rs]
            at_budget = [[row for row in r if row[1] <= a.budget][-1][2] for r in rs]

            k = len(rs)

            def rng(v, f, k=k):
                if len(v) < k:
                    return "-" if not v else f"{f(np.median(v))} ({len(v)}/{k})"
                return f"{f(np.median(v))} [{f(min(v))}-{f(max(v))}]"

            print(f"  {m:<12} {rng(ns, lambda x: f'{x:.0f}'):>16} "
                  f"{rng([n * spe for n in ns], lambda x: f'{x:.0f}'):>12} "
                  f"{rng(ts, lambda x: f'{x:.1f}'):>14} {np.median(total):7.0f} "
                  f"{np.median([r[-1][0] for r in rs]):9.1f} "
                  f"{np.median(ends):12.6g} {np.median(at_budget):12.6g} {warm[m]:9.1f}")
        out[name] = {"parameters": n_par, "sims_per_eval": spe, "best": best,
                     "runs": {m: [[list(row) for row in r] for r in rs] for m, rs in runs.items()},
                     "warm_up_s": warm}
    if a.json:
        Path(a.json).write_text(json.dumps(out) + "\n")
    if a.plot:
        _plot(out, methods, a.plot)
    return 0


def _plot(out, methods, path):
    """Median simulations to within 1 % of the best against the number of parameters, one line
    per method, broken where the method did not get within 1 % on every seed there (an x in
    the method's colour above the data marks each such problem)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jadrc.io import files

    fig, ax = plt.subplots(figsize=(8.5, 4.8))
    top = 1.0
    pts = {}
    for d in sorted(out.values(), key=lambda d: d["parameters"]):
        target = d["best"] * 1.01
        for m in methods:
            if m not in d["runs"]:  # not run on this problem (--gradient-free-max)
                continue
            hits = [_to_within(r, target)[0] for r in d["runs"][m]]
            ns = [h * d["sims_per_eval"] for h in hits if h is not None]
            pts.setdefault(m, []).append((d["parameters"], float(np.median(ns)) if
                                          len(ns) == len(hits) else np.nan))
            top = max([top, *ns])
    for i, m in enumerate(methods):
        if m not in pts:
            continue
        x, y = (np.array(v, float) for v in zip(*pts[m]))
        # the default tuner wide and pale underneath: where it coincides with L-BFGS alone
        # (its first stage) both stay visible
        wide = dict(lw=7, alpha=0.35, ms=12, zorder=1) if m == "auto" else dict(zorder=2)
        ax.plot(x, y, "o-", color=f"C{i}", label=LABELS.get(m, m), **wide)  # NaN: a gap
        miss = x[np.isnan(y)]
        if miss.size:
            ax.plot(miss, np.full(miss.size, top * 1.5 * 1.25 ** i), "x", color=f"C{i}", ms=8,
                    mew=2)
    ax.plot([], [], "kx", ms=8, mew=2, label="not within 1 % on every seed")
    ax.set(xscale="log", yscale="log", xlabel="tuned parameters",
           ylabel="simulations to within 1 % of the best (median)",
           title="Simulations to reach the best objective, per method")
    ax.set_xticks(sorted({d["parameters"] for d in out.values()}))
    ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    files.atomic_savefig(fig, Path(path), dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())

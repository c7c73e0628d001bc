"""The Ogunnaike-Ray 3 x 3 column: its open-loop numbers, and DDC of it (hand and tuned).

    python sims/ogunnaike_ray.py --out DIR [--tuned RESULT_JSON]

Open loop: a unit step on each input of the simulated plant (``jadrc.plants.ProcessMatrix``,
dt = 0.1 min), read back as each element's gain (the output at 400 min) and dead time (the last
sample before the output moves), against the published model (Ogunnaike, Lemaire, Morari & Ray
1983, as tabulated by Luyben 1986).

Closed loop: the scenario of ``tuning/ogunnaike_ray.toml`` (setpoint steps on y1, y2, y3 in
turn, then a load on the steam) under the spec's hand tuning (wc = 0.05, wo = 5 wc on every
loop) and, with ``--tuned``, the final point of a ``jadrc autotune`` result.json; each loop's
IAE and the loop's robustness (the scaled multivariable Ms and every loop's own Ms,
:mod:`jadrc.analysis.mimo`).

Writes open_loop.png (the nine step responses, the published gain and dead time marked),
closed_loop.png (outputs and controls), ogunnaike_ray.npz and summary.json.
"""

import argparse
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jadrc
from jadrc._params import set_params
from jadrc._rk4 import rk4
from jadrc.analysis.mimo import ddc_loop_analysis, worst_case
from jadrc.config.spec import load_spec
from jadrc.io import files
from jadrc.plants import ProcessMatrix
from jadrc.plants.matrix import OGUNNAIKE_RAY

jax.config.update("jax_enable_x64", True)

REPO = Path(__file__).resolve().parents[1]
DT = 0.1
T_OPEN = 400.0


def open_loop():
    """``(t, Y)``: ``Y[k, i, j]`` the simulated response of ``y_i`` to a unit step on ``u_j``."""
    p = ProcessMatrix.ogunnaike_ray(dt=DT)
    n = int(round(T_OPEN / DT))

    @jax.jit
    def run(j):
        def sample(x, k):
            xs, ue = p.sample_input(x, jnp.zeros(3).at[j].set(1.0))
            f = lambda t, z: p.dynamics(t, z, ue, jnp.zeros(3))  # noqa: E731
            xs = jax.lax.fori_loop(0, 10, lambda _, z: rk4(f, z, 0.0, DT / 10), xs)
            return xs, p.output(xs)

        return jax.lax.scan(sample, p.initial_state(), jnp.arange(n))[1]

    Y = np.stack([np.asarray(run(j)) for j in range(3)], axis=-1)
    return DT * np.arange(1, n + 1), Y


def read_back(t, Y):
    """Each element's gain (the last value) and dead time (the last sample still at rest)."""
    gains = Y[-1]
    dead = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            moved = np.flatnonzero(np.abs(Y[:, i, j]) > 1e-12 * np.abs(gains[i, j]))
            dead[i, j] = t[moved[0]] - DT  # the step is applied at 0; y(k dt) moves at k = m + 1
    return gains, dead


def closed_loop(spec, params):
    """The spec's scenario under the spec's controller with ``params`` set."""
    ctrl = set_params(spec.controller, list(params), list(params.values()))
    kw = dict(spec.sim_kwargs)
    res = jadrc.simulate(spec.plant, ctrl, save_every=10, **kw)
    an = ddc_loop_analysis(ctrl, spec.plant)
    a, loops = worst_case(an), an.loops
    return res, {"iae": np.asarray(res.metrics.iae).tolist(),
                 "diverged": bool(res.metrics.diverged), "ms": a["ms"],
                 "loop_ms": [lo["ms"] for lo in loops], "stable": a["stable"],
                 "params": {k: float(v) for k, v in params.items()}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/ogunnaike_ray")
    ap.add_argument("--tuned", help="a jadrc autotune result.json: its final point is compared")
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    t, Y = open_loop()
    gains, dead = read_back(t, Y)
    summary = {"open_loop": {"gain": gains.tolist(), "dead_time_min": dead.tolist(),
                             "published_gain": [list(r) for r in OGUNNAIKE_RAY["K"]],
                             "published_dead_time_min": [list(r) for r in
                                                         OGUNNAIKE_RAY["dead_time"]]}}
    spec = load_spec(REPO / "tuning" / "ogunnaike_ray.toml")
    runs = {"hand": closed_loop(spec, {})}
    if args.tuned:
        final = json.loads(Path(args.tuned).read_text())["final"]["params"]
        runs["tuned"] = closed_loop(spec, final)
    summary["closed_loop"] = {k: v[1] for k, v in runs.items()}
    arrays = {"t_open": t, "y_open": Y}
    for k, (res, _) in runs.items():
        arrays.update({"t": np.asarray(res.t), "r": np.asarray(res.r), f"y_{k}": np.asarray(res.y),
                       f"u_{k}": np.asarray(res.u)})
    files.atomic_savez(out / "ogunnaike_ray.npz", **arrays)
    files.atomic_write_json(out / "summary.json", summary)
    if not args.no_figures:
        _figures(out, t, Y, runs)
    print("open loop (simulated / published):")
    for i in range(3):
        K, th = OGUNNAIKE_RAY["K"][i], OGUNNAIKE_RAY["dead_time"][i]
        print("  " + "   ".join(f"K{i + 1}{j + 1} {gains[i, j]:9.4g} / {K[j]:<7g} theta "
                                f"{dead[i, j]:4.1f} / {th[j]:<4g}" for j in range(3)))
    for k, (_, s) in runs.items():
        print(f"{k}: IAE {np.round(s['iae'], 4).tolist()}, Ms {s['ms']:.3f} (loops "
              f"{np.round(s['loop_ms'], 3).tolist()}), diverged {s['diverged']}")
    return 1 if any(s["diverged"] for _, s in runs.values()) else 0


def _figures(out, t, Y, runs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ("y1 overhead EtOH (mol frac)", "y2 side-stream EtOH (mol frac)",
             "y3 tray-19 temperature (deg C)")
    inputs = ("u1 reflux", "u2 side draw", "u3 steam pressure")
    fig, axes = plt.subplots(3, 3, figsize=(12, 8), sharex=True)
    for i in range(3):
        for j in range(3):
            ax = axes[i, j]
            ax.plot(t, Y[:, i, j], label="simulated")
            ax.axhline(OGUNNAIKE_RAY["K"][i][j], color="k", ls="--", lw=1, label="published gain")
            ax.axvline(OGUNNAIKE_RAY["dead_time"][i][j], color="C3", ls=":", lw=1.2,
                       label="published dead time")
            ax.set_xscale("log")
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(f"unit step on {inputs[j]}")
            if j == 0:
                ax.set_ylabel(names[i], fontsize=8)
            if i == 2:
                ax.set_xlabel("time (min, log)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Ogunnaike-Ray column: open-loop step responses (per unit input)")
    fig.tight_layout()
    files.atomic_savefig(fig, out / "open_loop.png", dpi=100)
    plt.close(fig)
    fig, axes = plt.subplots(2, 3, figsize=(14, 6), sharex=True)
    for k, (res, s) in runs.items():
        tt = np.asarray(res.t)
        for i in range(3):
            axes[0, i].plot(tt, np.asarray(res.y)[:, i],
                            label=f"{k} (IAE {s['iae'][i]:.3g}, Ms {s['ms']:.2f})")
            axes[1, i].plot(tt, np.asarray(res.u)[:, i], label=k)
    res0 = next(iter(runs.values()))[0]
    for i in range(3):
        axes[0, i].plot(np.asarray(res0.t), np.asarray(res0.r)[:, i], "k--", lw=1,
                        label="setpoint")
        axes[0, i].set_ylabel(names[i], fontsize=8)
        axes[1, i].set_ylabel(inputs[i] + " (deviation)", fontsize=8)
        axes[1, i].set_xlabel("time (min)")
        axes[0, i].legend(fontsize=7)
    for ax in axes.ravel():
        ax.axvline(220.0, color="0.6", ls=":", lw=1)
        ax.grid(alpha=0.3)
    fig.suptitle("Ogunnaike-Ray column, DDC: setpoint steps at 10, 80, 150 min, steam load at "
                 "220 min (dotted)")
    fig.tight_layout()
    files.atomic_savefig(fig, out / "closed_loop.png", dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())

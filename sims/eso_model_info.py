"""Figs. 1-2 of the dissertation (§3.3.1): ESO1 / ESO2 / ESO3 on the nonlinear plant (3.7).

    python sims/eso_model_info.py --out DIR

Plant y'' = y'^3 + y + w + u, LADRC wc = 4.5, wo = 20 rad/s, b0 = 1, discrete (ZOH current
observer) at 1 kHz, unit step at t = 1 s, +-20 pulse disturbance (period 4 s, width 5 %, delay
4 s), 8 s.  ESO1: no plant information; ESO2: f_partial = y'^3 known; ESO3: y'^3 + y known
(the known part enters the ESO as h = d f_known / dt on the estimates, eq. 4.3).
Writes fig1_estimation_errors.png, fig2_performance.png, eso_model_info.npz and summary.json.
"""

import argparse
from pathlib import Path

import jax
import numpy as np

import jadrc
from jadrc.io import files, plotting
from jadrc.plants import Nonlinear37
from jadrc.signals import PulseTrain, Step

jax.config.update("jax_enable_x64", True)  # reference reproduction in float64

LEVELS = {"eso1": "none", "eso2": "partial", "eso3": "complete"}


def run(dt=1e-3, t_final=8.0):
    plant = Nonlinear37()
    out = {}
    for name, level in LEVELS.items():
        ctrl = jadrc.LADRC(2, b0=1.0, wc=4.5, wo=20.0, dt=dt, model=plant.eso_model(level))
        out[name] = jadrc.simulate(
            plant, ctrl, t_final=t_final, reference=Step(1.0, 1.0),
            disturbance=PulseTrain(20.0, 4.0, 0.05, 4.0, bipolar=True))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    args = ap.parse_args(argv)
    out = Path(args.out)
    runs = run()
    arrays = {"t": np.asarray(runs["eso1"].t)}
    summary = {}
    for k, r in runs.items():
        arrays[f"y_{k}"] = np.asarray(r.y[:, 0])
        arrays[f"u_{k}"] = np.asarray(r.u[:, 0])
        arrays[f"x_{k}"] = np.asarray(r.x)
        arrays[f"xhat_{k}"] = np.asarray(r.xhat)
        arrays[f"f_{k}"] = np.asarray(r.f[:, 0])
        err = np.asarray(r.ext) - np.asarray(r.xhat)
        late = arrays["t"] >= 4.0
        summary[k] = {
            "max_abs_error_y": float(np.abs(err[:, 0]).max()),
            "max_abs_error_ydot": float(np.abs(err[:, 1]).max()),
            "max_abs_error_f": float(np.abs(err[:, 2]).max()),
            "rms_error_f": float(np.sqrt(np.mean(err[:, 2] ** 2))),
            "ise_after_disturbance": float(np.sum((arrays[f"y_{k}"][late] - 1.0) ** 2) * 1e-3),
            "ise": float(r.metrics.ise[0]),
            "peak_abs_u": float(r.metrics.peak_u[0]),
            "diverged": bool(r.metrics.diverged),
        }
    files.atomic_savez(out / "eso_model_info.npz", **arrays)
    files.atomic_write_json(out / "summary.json", summary)
    named = {"ESO1": runs["eso1"], "ESO2": runs["eso2"], "ESO3": runs["eso3"]}
    for fname, fn, title in (
            ("fig1_estimation_errors.png", plotting.plot_estimation_errors,
             "Fig. 1: errors between actual and estimated states"),
            ("fig2_performance.png", plotting.plot_response, "Fig. 2: LADRC with different ESOs")):
        fig = fn(named, title=title)
        files.atomic_savefig(fig, out / fname, dpi=110)
        plotting.close(fig)
    for k, s in summary.items():
        print(f"{k}: max|e_y| {s['max_abs_error_y']:.4f}  max|e_ydot| {s['max_abs_error_ydot']:.3f}"
              f"  max|e_f| {s['max_abs_error_f']:.2f}  rms e_f {s['rms_error_f']:.3f}"
              f"  ISE(t>=4) {s['ise_after_disturbance']:.5f}  peak|u| {s['peak_abs_u']:.1f}")
    print(f"wrote {out}/")


if __name__ == "__main__":
    main()

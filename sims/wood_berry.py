"""Figs. 7-8 of the dissertation (§6.1): DDC of the Wood-Berry column against DMC.

    python sims/wood_berry.py --out DIR [--delays]

Column (6.1) with the dead times set to zero as in the text (``--delays``: the published 1, 3,
7, 3 min). Setpoints r1 = 0, r2 = 1 from t = 0; an unmeasured feed disturbance of 0.735 on
50 <= t < 100 min through D(s) = [3.8/(14.9s+1), 4.9/(13.2s+1)]; 0-180 min.

* DDC: two first-order ADRC loops, wc = 0.2, wo = 3 (rad/min), b0 = (0.8, -1.4), sampled every
  0.01 min (wo dt = 0.03).  With ``--delays`` each loop's ESO is fed its control delayed by its
  own channel's dead time (1 and 3 min; the delayed-input ESO): without that the DDC diverges at
  this tuning.
* DMC: model horizon 120, 1-min sampling, prediction horizon 90, control horizon 30, output
  weights [1, 1], move weights [0.1, 0.1] (MATLAB convention: inside the squares), output-bias
  feedback, the plant's own step responses as the model (no model error).

Writes wood_berry.png (Figs. 7-8: outputs and controls of both loops), wood_berry.npz (``t``, ``r``
(T x 2), ``y_ddc``, ``u_ddc``, ``y_mpc``, ``u_mpc`` (T x 2), ``d``; 1-min samples) and
summary.json (IAE of both controllers, overall and from the disturbance on).
"""

import argparse
from pathlib import Path

import jax
import numpy as np

import jadrc
from jadrc.control.dmc import DMC
from jadrc.io import files
from jadrc.plants import WoodBerry
from jadrc.signals import Constant, Stack, Steps

jax.config.update("jax_enable_x64", True)

T_FINAL = 180.0
DT = 0.01
REFERENCE = Stack([Constant(0.0), Constant(1.0)])
FEED = Steps(times=[50.0, 100.0], values=[0.735, 0.0])


def run(delays=False, wc=0.2, wo=3.0, b0=(0.8, -1.4)):
    """Both loops; returns a dict of 1-min-sampled arrays and the IAE table."""
    plant_ddc = WoodBerry(delays=delays, dt=DT) if delays else WoodBerry()
    ddc = jadrc.DDC([1, 1], b0=list(b0), wc=wc, wo=wo, dt=DT,
                    input_delays=(1.0, 3.0) if delays else None)
    every = int(round(1.0 / DT))
    rd = jadrc.simulate(plant_ddc, ddc, t_final=T_FINAL, reference=REFERENCE,
                        disturbance=FEED, save_every=every)
    plant_mpc = WoodBerry(delays=delays, dt=1.0) if delays else WoodBerry()
    mpc = DMC.for_plant(plant_mpc)
    rm = jadrc.simulate(plant_mpc, mpc, t_final=T_FINAL, reference=REFERENCE,
                        disturbance=FEED, substeps=20)
    t = np.asarray(rm.t)
    out = dict(t=t, r=np.asarray(rm.r), y_ddc=np.asarray(rd.y), u_ddc=np.asarray(rd.u),
               y_mpc=np.asarray(rm.y), u_mpc=np.asarray(rm.u), d=np.asarray(rm.w)[:, 0])
    iae = {}
    for name in ("ddc", "mpc"):
        e = np.abs(out["r"] - out[f"y_{name}"])
        after = t >= 50.0
        iae[name] = {"iae": (e.sum(0) * 1.0).tolist(), "iae_after_disturbance":
                     (e[after].sum(0) * 1.0).tolist()}
    diverged = bool(rd.metrics.diverged) or bool(rm.metrics.diverged)
    return out, iae, diverged


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/wood_berry")
    ap.add_argument("--delays", action="store_true", help="with the published dead times")
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    arrays, iae, diverged = run(delays=args.delays)
    files.atomic_savez(out / "wood_berry.npz", **arrays)
    summary = {"delays": args.delays, "diverged": diverged, **{k: v for k, v in iae.items()},
               "peak_u_ddc": np.abs(arrays["u_ddc"]).max(0).tolist(),
               "peak_u_mpc": np.abs(arrays["u_mpc"]).max(0).tolist(),
               "range_y_ddc": [arrays["y_ddc"].min(0).tolist(), arrays["y_ddc"].max(0).tolist()]}
    files.atomic_write_json(out / "summary.json", summary)
    if not args.no_figures:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t = arrays["t"]
        fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
        for i in range(2):
            ax = axes[0, i]
            ax.plot(t, arrays["r"][:, i], "k--", lw=1, label="setpoint")
            ax.plot(t, arrays["y_ddc"][:, i], label="DDC")
            ax.plot(t, arrays["y_mpc"][:, i], label="DMC")
            ax.set_ylabel(f"y{i + 1} (wt %)")
            ax.set_title(f"Fig. {7 + i}: loop {i + 1}")
            ax = axes[1, i]
            ax.plot(t, arrays["u_ddc"][:, i], label="DDC")
            ax.plot(t, arrays["u_mpc"][:, i], label="DMC")
            ax.set_ylabel(f"u{i + 1} (lb/min)")
            ax.set_xlabel("time (min)")
        for ax in axes.ravel():
            ax.axvspan(50, 100, color="0.9", zorder=0)
            ax.grid(alpha=0.3)
        axes[0, 0].legend()
        fig.suptitle("Wood-Berry column" + (" with dead times" if args.delays else "")
                     + ": feed disturbance on 50-100 min (shaded)")
        fig.tight_layout()
        files.atomic_savefig(fig, out / "wood_berry.png", dpi=110)
        plt.close(fig)
    for k, v in summary.items():
        print(f"{k}: {v}")
    return 1 if diverged else 0


if __name__ == "__main__":
    raise SystemExit(main())

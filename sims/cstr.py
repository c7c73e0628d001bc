"""Figs. 11-13 of the dissertation (§6.2): DDC of the nonlinear CSTR under measurement noise.

    python sims/cstr.py --out DIR

Loops: conversion y1 by the feed Fin (order 1, b0 = -0.5) and reactor temperature y2 by the
coolant flow Fw (order 2 through the jacket, b0 = -0.03), sampled every 0.1 s, Fin in
[0, 0.03] m^3/s and Fw in [0, 30] kg/s.  Setpoint changes over 0-2000 s: conversion 0.62 -> 0.70
(300 s) -> 0.55 (1200 s), temperature 304.9 -> 310 K (700 s) -> 303 K (1500 s).  Measurement
noise of about 1 % (conversion, std 0.006) and 0.1 % (temperature, std 0.3 K) of the signals.
The two tuning sets of the text, (wc, wo) = (0.2, 0.03) and (1, 0.15) on both loops.  The
plant starts at its steady state under Fin = 0.0075, Fw = 7 and the loops take over without a
bump (``DDC.init_bumpless``).

Writes cstr.png (Figs. 11-13: outputs, controls, tracking errors), cstr.npz (``t``, ``r``
(T x 2), ``y_set1``, ``u_set1``, ``y_set2``, ``u_set2`` (T x 2), 1-s samples) and summary.json
(IAE, final errors, the noise-induced control variance of each set from a noise-free twin).
"""

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jadrc
from jadrc.io import files
from jadrc.plants import CSTR
from jadrc.signals import Stack, Steps, WhiteNoise

jax.config.update("jax_enable_x64", True)

DT = 0.1
T_FINAL = 2000.0
SETS = {"set1": (0.2, 0.03), "set2": (1.0, 0.15)}
NOISE = WhiteNoise(std=jnp.array([0.006, 0.3]))


def scenario():
    plant = CSTR()
    y0 = np.asarray(plant.output(plant.initial_state()))
    ref = Stack([Steps(times=[300.0, 1200.0], values=[0.70, 0.55], initial=float(y0[0])),
                 Steps(times=[700.0, 1500.0], values=[310.0, 303.0], initial=float(y0[1]))])
    return plant, ref


def controller(wc, wo):
    return jadrc.DDC([1, 2], b0=[-0.5, -0.03], wc=wc, wo=wo, dt=DT, u_min=[0.0, 0.0],
                     u_max=[0.03, 30.0])


U0 = (0.0075, 7.0)


def run(wc, wo, *, save_every=10, noise_twin=False, t_final=T_FINAL):
    plant, ref = scenario()
    ctrl = controller(wc, wo)
    y0 = plant.output(plant.initial_state())
    return jadrc.simulate(plant, ctrl, t_final=t_final, reference=ref, noise=NOISE,
                          key=jax.random.PRNGKey(0), save_every=save_every,
                          noise_twin=noise_twin, controller_state=ctrl.init_bumpless(y0, U0))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/cstr")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--t-final", type=float, default=T_FINAL, help="horizon, s (default 2000)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    arrays, summary = {}, {}
    diverged = False
    for name, (wc, wo) in SETS.items():
        res = run(wc, wo, t_final=args.t_final)
        twin = run(wc, wo, save_every=10, noise_twin=True, t_final=args.t_final).metrics
        arrays.setdefault("t", np.asarray(res.t))
        arrays.setdefault("r", np.asarray(res.r))
        arrays[f"y_{name}"] = np.asarray(res.y)
        arrays[f"u_{name}"] = np.asarray(res.u)
        diverged |= bool(res.metrics.diverged)
        summary[name] = {"wc": wc, "wo": wo, "iae": np.asarray(res.metrics.iae).tolist(),
                         "final_error": np.asarray(res.metrics.final_error).tolist(),
                         "noise_induced_u_var": np.asarray(twin.u_noise_var).tolist(),
                         "u_range": [arrays[f"u_{name}"].min(0).tolist(),
                                     arrays[f"u_{name}"].max(0).tolist()]}
    summary["diverged"] = diverged
    files.atomic_savez(out / "cstr.npz", **arrays)
    files.atomic_write_json(out / "summary.json", summary)
    if not args.no_figures:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t = arrays["t"]
        fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
        labels = ("conversion", "T (K)")
        ulabels = ("Fin (m^3/s)", "Fw (kg/s)")
        for i in range(2):
            axes[0, i].plot(t, arrays["r"][:, i], "k--", lw=1, label="setpoint")
            for name, (wc, wo) in SETS.items():
                lab = f"wc={wc}, wo={wo}"
                axes[0, i].plot(t, arrays[f"y_{name}"][:, i], lw=1, label=lab)
                axes[1, i].plot(t, arrays[f"u_{name}"][:, i], lw=0.8, label=lab)
                axes[2, i].plot(t, arrays["r"][:, i] - arrays[f"y_{name}"][:, i], lw=0.8,
                                label=lab)
            axes[0, i].set_ylabel(labels[i])
            axes[1, i].set_ylabel(ulabels[i])
            axes[2, i].set_ylabel("tracking error")
            axes[2, i].set_xlabel("time (s)")
        axes[0, 0].set_title("Fig. 11: outputs")
        axes[1, 0].set_title("Fig. 12: controls")
        axes[2, 0].set_title("Fig. 13: tracking errors")
        axes[0, 0].legend(fontsize=8)
        for ax in axes.ravel():
            ax.grid(alpha=0.3)
        fig.tight_layout()
        files.atomic_savefig(fig, out / "cstr.png", dpi=110)
        plt.close(fig)
    for k, v in summary.items():
        print(f"{k}: {v}")
    return 1 if diverged else 0


if __name__ == "__main__":
    raise SystemExit(main())

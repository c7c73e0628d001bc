"""Fig. 9 of the dissertation (§6.1.2): DDC with the non-dominant input-output pairing.

    python sims/wrong_pairing.py --out DIR

System (6.3): ``y1' = f1 + b11 u1 + b12 u2``, ``y2' = f2 + b21 u1 + b22 u2`` with
``b12 = 5 b11`` and ``b21 = 5 b22``, built as the Wood-Berry column with the off-diagonal gains
changed to give those high-frequency gains (``K12 = 5 b11 T12``, ``K21 = 5 b22 T21``).  u1 stays
on loop 1 and u2 on loop 2 (the wrong choice), DDC as in Figs. 7-8 (b0 = (0.8, -1.4),
wc = 0.2, wo = 3); r = 0, the feed disturbance of 0.735 on 50-100 min; 0-300 min.

The text reports that both loops still settle.  They do not here, and a short argument says why.
Loop i cancels its estimate of the coupling ``b_ij u_j``, and that estimate lags the truth.  With
``u = B0^-1 (v - fhat)`` the estimate obeys roughly ``fhat' = wo (f - fhat)`` with
``f = F0 + (B - B0) u``, which gives ``fhat' = -wo B B0^-1 fhat + ...``.  That is stable only if
every eigenvalue of ``M = B B0^-1`` has a positive real part; it is the MIMO form of the SISO
condition ``b / b0 > 0``, and a faster observer only makes it diverge faster.  For
``b12 b21 = 25 b11 b22``, ``M = [[1, 5 b11/b22], [5 b22/b11, 1]]`` has eigenvalues 1 +- 5, whatever
the b0 of the right signs (-3.8 and 5.8 for b0 = (0.8, -1.4)).  So the run diverges; it is
flagged, frozen at the divergence bound, with no NaN.  The same DDC with the dominant pairing (u2
on loop 1, u1 on loop 2, b0 = the dominant gains, the choice the relative gain array makes) gives
eigenvalues 1.2 and 0.8 and settles; it is plotted beside it.

Writes wrong_pairing.png, wrong_pairing.npz (``t``, ``y``, ``u`` (T x 2) of the wrong pairing,
``y_dominant``, ``u_dominant`` of the dominant one; 1-min samples) and summary.json.
"""

import argparse
from pathlib import Path

import jax
import numpy as np

import jadrc
from jadrc.control.ddc import relative_gains
from jadrc.io import files
from jadrc.plants import WoodBerry
from jadrc.plants.distillation import K, T
from jadrc.signals import Steps

jax.config.update("jax_enable_x64", True)

DT = 0.01
FEED = Steps(times=[50.0, 100.0], values=[0.735, 0.0])


def plant():
    K_, T_ = np.array(K), np.array(T)
    b11, b22 = K_[0, 0] / T_[0, 0], K_[1, 1] / T_[1, 1]
    K_[0, 1] = 5 * b11 * T_[0, 1]
    K_[1, 0] = 5 * b22 * T_[1, 0]
    return WoodBerry(K=K_)


def loop_matrix(B, b0, pairing):
    """``M = B P B0^-1``: the fast-ESO loop dynamics ``y' = M v`` (P maps loops to inputs)."""
    P = np.zeros((2, 2))
    for i, j in enumerate(pairing):
        P[j, i] = 1.0
    return B @ P @ np.diag(1.0 / np.asarray(b0))


def run(pairing, b0, t_final=300.0):
    ddc = jadrc.DDC([1, 1], b0=list(b0), wc=0.2, wo=3.0, dt=DT, pairing=pairing)
    return jadrc.simulate(plant(), ddc, t_final=t_final, reference=0.0, disturbance=FEED,
                          save_every=int(round(1.0 / DT)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/wrong_pairing")
    ap.add_argument("--no-figures", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    B = plant().high_frequency_gains()
    wrong = run((0, 1), (0.8, -1.4))
    b0_dom = (B[0, 1], B[1, 0])
    dom = run((1, 0), b0_dom)
    arrays = dict(t=np.asarray(wrong.t), y=np.asarray(wrong.y), u=np.asarray(wrong.u),
                  y_dominant=np.asarray(dom.y), u_dominant=np.asarray(dom.u))
    summary = {
        "B": B.tolist(), "relative_gain_array": relative_gains(B).tolist(),
        "wrong": {"diverged": bool(wrong.metrics.diverged),
                  "t_diverged": float(wrong.metrics.t_diverged),
                  "eig_M": [str(v) for v in np.linalg.eigvals(loop_matrix(B, (0.8, -1.4),
                                                                          (0, 1)))]},
        "dominant": {"b0": list(map(float, b0_dom)), "diverged": bool(dom.metrics.diverged),
                     "final_error": np.asarray(dom.metrics.final_error).tolist(),
                     "max_abs_error": np.asarray(dom.metrics.max_abs_error).tolist(),
                     "eig_M": [str(v) for v in np.linalg.eigvals(loop_matrix(B, b0_dom,
                                                                             (1, 0)))]},
    }
    files.atomic_savez(out / "wrong_pairing.npz", **arrays)
    files.atomic_write_json(out / "summary.json", summary)
    if not args.no_figures:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t = arrays["t"]
        fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
        tdiv = summary["wrong"]["t_diverged"]
        show = t <= (tdiv if np.isfinite(tdiv) else t[-1])
        for i in range(2):
            axes[0, i].plot(t[show], arrays["y"][show, i], label="wrong pairing (as in (6.3))")
            axes[0, i].plot(t, arrays["y_dominant"][:, i], label="dominant pairing")
            axes[0, i].set_ylabel(f"y{i + 1} (wt %)")
            axes[1, i].plot(t[show], arrays["u"][show, i])
            axes[1, i].plot(t, arrays["u_dominant"][:, i])
            axes[1, i].set_ylabel(f"u{i + 1} (lb/min)")
            axes[1, i].set_xlabel("time (min)")
        for ax in axes.ravel():
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        ev = ", ".join(f"{complex(v).real:.2g}" for v in summary["wrong"]["eig_M"])
        fig.suptitle(f"Fig. 9: the non-dominant pairing diverges at t = {tdiv:.1f} min "
                     f"(eig(B B0^-1) = {ev}); the dominant pairing settles")
        fig.tight_layout()
        files.atomic_savefig(fig, out / "wrong_pairing.png", dpi=110)
        plt.close(fig)
    for k, v in summary.items():
        print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

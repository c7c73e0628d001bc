"""Figs. 4-5 of the dissertation (§3.3.2): ADRC of an ECP Model 220-like motion stage.

    python sims/motion_control.py --out DIR

The hardware is replaced by :class:`jadrc.plants.MotionStage` (b = 25 at the nominal inertia,
viscous + Coulomb friction, ±0.5 V drive dead zone), sampled at 1 kHz, control limited to ±3.5 V.

* Fig. 4: the stage with the ESO's compensation u = (u0 - fhat)/b0, b0 = 25, wo = 300, driven by
  u0 = 1, against the ideal double integrator y'' = u0 (y = t^2/2).
* Fig. 5: LADRC wc = 50, wo = 100, b0 = 25: the nominal stage against inertia x2 with a torque
  disturbance of 15 % of the drive's peak torque from t = 2 s; controller unchanged.  The
  reference is a smooth 0 -> 1 move over 1 s (a motion profile, as a servo test bed is driven;
  the dissertation does not say which).  The same comparison with a raw unit step, where the
  ±3.5 V limit saturates the loop, is in fig5_step.png and the ``*_step`` arrays.

Writes fig4_compensation.png, fig5_robustness.png, fig5_step.png, motion_control.npz and
summary.json.
"""

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

import jadrc
from jadrc.io import files, plotting
from jadrc.plants import MotionStage
from jadrc.signals import Signal, SmoothStep, Step

jax.config.update("jax_enable_x64", True)  # reference reproduction in float64


class Compensator(jadrc.LADRC):
    """The ESO's disturbance compensation alone: u = (r^(n) - fhat)/b0, with r^(n) = u0."""

    def control(self, xhat, r):
        return (r[self.order] - xhat[self.order]) / self.b0


class Parabola(Signal):
    """r(t) = t^2/2: its second derivative, the virtual input u0, is 1."""

    def __call__(self, t):
        return 0.5 * jnp.asarray(t) ** 2


def run(dt=1e-3, t_final=4.0):
    nominal = MotionStage()
    comp = Compensator(2, b0=25.0, wc=1.0, wo=300.0, dt=dt, u_min=-3.5, u_max=3.5)
    r4 = jadrc.simulate(nominal, comp, t_final=t_final, reference=Parabola())
    ctrl = jadrc.LADRC(2, b0=25.0, wc=50.0, wo=100.0, dt=dt, u_min=-3.5, u_max=3.5)
    heavy = MotionStage(inertia_scale=2.0)
    torque = Step(2.0, 0.15 * float(heavy.peak_torque))
    fig5 = {}
    for name, ref in (("profile", SmoothStep(0.0, 1.0, 1.0, smoothness=2)),
                      ("step", Step(0.0, 1.0))):
        fig5[name] = (jadrc.simulate(nominal, ctrl, t_final=t_final, reference=ref),
                      jadrc.simulate(heavy, ctrl, t_final=t_final, reference=ref,
                                     disturbance=torque))
    return r4, fig5


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="output directory")
    args = ap.parse_args(argv)
    out = Path(args.out)
    r4, fig5 = run()
    r5n, r5p = fig5["profile"]
    s5n, s5p = fig5["step"]
    t = np.asarray(r4.t)
    arrays = {"t": t, "y_ideal": 0.5 * t**2, "y_comp": np.asarray(r4.y[:, 0]),
              "u_comp": np.asarray(r4.u[:, 0]),
              "y_nominal": np.asarray(r5n.y[:, 0]), "y_perturbed": np.asarray(r5p.y[:, 0]),
              "u_nominal": np.asarray(r5n.u[:, 0]), "u_perturbed": np.asarray(r5p.u[:, 0]),
              "r": np.asarray(r5n.r[:, 0]),
              "y_nominal_step": np.asarray(s5n.y[:, 0]),
              "y_perturbed_step": np.asarray(s5p.y[:, 0]),
              "u_nominal_step": np.asarray(s5n.u[:, 0]),
              "u_perturbed_step": np.asarray(s5p.u[:, 0])}
    files.atomic_savez(out / "motion_control.npz", **arrays)
    e_n = arrays["r"] - arrays["y_nominal"]
    e_p = arrays["r"] - arrays["y_perturbed"]
    acc = np.gradient(np.gradient(arrays["y_comp"], t), t)
    summary = {
        "fig4_max_abs_deviation_from_ideal": float(
            np.abs(arrays["y_comp"] - arrays["y_ideal"]).max()),
        "fig4_final_output": float(arrays["y_comp"][-1]),
        "fig4_ideal_final_output": float(arrays["y_ideal"][-1]),
        "fig4_max_abs_acceleration_error_after_0.2s": float(
            np.abs(acc[(t >= 0.2) & (t <= t[-3])] - 1).max()),
        "fig5_max_abs_output_difference": float(np.abs(e_n - e_p).max()),
        "fig5_max_abs_tracking_error": {"nominal": float(np.abs(e_n).max()),
                                        "perturbed": float(np.abs(e_p).max())},
        "fig5_peak_abs_u": {"nominal": float(np.abs(arrays["u_nominal"]).max()),
                            "perturbed": float(np.abs(arrays["u_perturbed"]).max())},
        "fig5_step_max_abs_output_difference": float(
            np.abs(arrays["y_nominal_step"] - arrays["y_perturbed_step"]).max()),
        "fig5_step_overshoot": {"nominal": float(arrays["y_nominal_step"].max() - 1),
                                "perturbed": float(arrays["y_perturbed_step"].max() - 1)},
        "diverged": [bool(r.metrics.diverged) for r in (r4, r5n, r5p, s5n, s5p)],
    }
    files.atomic_write_json(out / "summary.json", summary)

    fig = Figure(figsize=(7, 5.5))
    axes = fig.subplots(2, 1, sharex=True)
    axes[0].plot(t, arrays["y_ideal"], "k--", label="ideal double integrator")
    axes[0].plot(t, arrays["y_comp"], label="stage + ESO compensation (b0=25, wo=300)")
    axes[0].set_ylabel("output")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, arrays["u_comp"])
    axes[1].set_ylabel("control signal (V)")
    axes[1].set_xlabel("time (s)")
    fig.suptitle("Fig. 4: compensated stage vs ideal double integrator")
    fig.tight_layout()
    files.atomic_savefig(fig, out / "fig4_compensation.png", dpi=110)
    plotting.close(fig)
    fig = plotting.plot_response({"nominal": r5n, "inertia x2 + 15 % torque at 2 s": r5p},
                                 title="Fig. 5: LADRC wc=50, wo=100, nominal vs perturbed")
    files.atomic_savefig(fig, out / "fig5_robustness.png", dpi=110)
    plotting.close(fig)
    fig = plotting.plot_response({"nominal": s5n, "inertia x2 + 15 % torque at 2 s": s5p},
                                 title="Fig. 5 with a raw unit step (control saturates at 3.5 V)")
    files.atomic_savefig(fig, out / "fig5_step.png", dpi=110)
    plotting.close(fig)
    for k, v in summary.items():
        print(f"{k}: {v}")
    print(f"wrote {out}/")


if __name__ == "__main__":
    main()

"""Figs. 15-23 of the dissertation (ch. 7): DDC of a MEMS gyroscope and rate estimation.

    python sims/mems_gyro.py --frate {50,100,200} --variation {nominal,perturbed} --out DIR
    python sims/mems_gyro.py --all --out DIR      # the six combinations and a metrics table

The Berkeley Z-axis gyroscope (7.1) (:class:`jadrc.plants.MEMSGyro`), Omega = 0.1 sin(2 pi
f_rate t), under the DDC of §7.5 (drive wc = 4.95e5, wo = 2.45e6; sense wc = 5e5, wo = 2e7; both
controls within +-100), sampled every dt = 1e-7 s (ZOH ESOs), drive reference 50 cos(84194.7 t),
sense reference 0, and the rate estimator (7.15)-(7.17) with tau = 6.7e-5 s.  ``perturbed``:
wn +10 %, wy +20 %, wxy +20 %, controller and estimator unchanged.  ``--noise``: ``literal``
(default; the printed PSDs used as they are in simulation units, the dissertation's setting),
``physical`` (scaled to simulation units, see jadrc.apps.gyro) or ``none``.

Writes, per run, ``{tag}_drive.png`` (Figs. 15 / 19), ``{tag}_sense.png`` (16 / 20),
``{tag}_rate.png`` (17 / 21 / 22 / 23), ``{tag}_controls.png`` (18), ``{tag}.npz`` (``t``, ``x``,
``y``, ``rx``, ``ud``, ``us``, ``omega``, ``omega_hat``, decimated by ``--save-every`` = 10: one
sample per 1 us) and ``{tag}_metrics.json``; ``--all`` also writes ``metrics.json`` and
``metrics.md`` (the table beside the dissertation's claims).  ``--estimator RESULT_JSON`` runs
a tuned estimator (``jadrc autotune tuning/mems_rate.toml``'s result.json; tags ``tuned_*``).
"""

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from jadrc.apps import gyro
from jadrc.io import files
from jadrc.plants import MEMSGyro

jax.config.update("jax_enable_x64", True)

FRATES = (50, 100, 200)
VARIATIONS = ("nominal", "perturbed")
NOISES = ("literal", "physical", "none")
CLAIMS = {"drive": "amplitude held at 50 after ~1 ms", "sense": "~0.01 % of the uncontrolled "
          "amplitude", "rate": "tracks after ~2.5 ms, steady-state peak error ~1 % of 0.1 rad/s"}


def make_plant(frate, variation):
    if variation == "perturbed":
        return MEMSGyro.perturbed(f_rate=float(frate))
    return MEMSGyro(f_rate=float(frate))


def make_noise(kind):
    return None if kind == "none" else gyro.GyroNoise(units=kind)


def settle_time(t, err, tol):
    """First time after which ``|err|`` stays below ``tol`` (NaN if it does not for the last
    2 % of the run)."""
    bad = np.nonzero(np.abs(err) >= tol)[0]
    if len(bad) == 0:
        return float(t[0])
    i = bad[-1] + 1
    return float(t[i]) if i < len(t) - max(1, len(t) // 50) else float("nan")


def run(frate, variation, *, noise="literal", dt=1e-7, t_final=0.1, save_every=10, seed=0,
        estimator=None, controller=None):
    """One run: ``(result, metrics dict)``."""
    plant = make_plant(frate, variation)
    ctrl = controller if controller is not None else gyro.dissertation_controller(dt)
    est = estimator if estimator is not None else gyro.RateEstimator()
    key = jax.random.PRNGKey(seed)
    t0 = time.perf_counter()
    res = gyro.simulate_gyro(plant, ctrl, est, t_final=t_final, noise=make_noise(noise),
                             key=key, save_every=save_every)
    jax.block_until_ready(res.metrics)
    wall = time.perf_counter() - t0
    open_ = gyro.simulate_gyro(plant, ctrl, est, t_final=t_final, noise=make_noise(noise),
                               key=key, sense_open=True)
    m = jax.tree.map(np.asarray, res.metrics)
    om0 = float(plant.omega0)
    t, x = np.asarray(res.t), np.asarray(res.x)
    amp = np.hypot(x[:, 0], x[:, 1] / gyro.DRIVE_FREQUENCY)
    err = np.asarray(res.omega_hat) - np.asarray(res.omega)
    open_peak = float(open_.metrics.sense_peak)
    out = {
        "frate": frate, "variation": variation, "noise": noise, "dt": dt, "t_final": t_final,
        "diverged": bool(m.diverged),
        "drive_amp_err_after_1ms": float(m.drive_amp_err),
        "drive_amp_err_pct": 100 * float(m.drive_amp_err) / gyro.DRIVE_AMPLITUDE,
        "drive_amp_within_1pct_from_s": settle_time(t, amp - gyro.DRIVE_AMPLITUDE, 0.5),
        "drive_track_err_after_1ms": float(m.drive_track_err),
        "sense_peak_after_1ms": float(m.sense_peak),
        "sense_uncontrolled_peak": open_peak,
        "sense_residual_pct": 100 * float(m.sense_peak) / open_peak,
        "rate_amp_err_pct": 100 * (float(m.rate_amp) - om0) / om0,
        "rate_lag_rad": float(m.rate_lag),
        "rate_lag_ms": 1e3 * float(m.rate_lag) / (2 * np.pi * frate),
        "rate_offset": float(m.rate_offset),
        "rate_peak_err_pct": 100 * float(m.rate_peak_err) / om0,
        "rate_rms_err_pct": 100 * float(m.rate_rms_err) / om0,
        "rate_within_5pct_from_s": settle_time(t, err, 0.05 * om0),
        "u_peak": [float(v) for v in m.u_peak],
        "u_peak_after_1ms": [float(v) for v in m.u_peak_after],
        "wall_s": wall, "steps": int(round(t_final / dt)), "save_every": save_every,
    }
    return res, out


def figures(res, tag, frate, variation, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(res.t)
    x = np.asarray(res.x)
    u = np.asarray(res.u)
    rx = np.asarray(res.rx)
    z0, z1 = 0.08, 0.0805  # the stabilized windows of the dissertation's figures
    if t[-1] < z1:  # a shorter run: its last 0.5 ms
        z0, z1 = t[-1] - 5e-4, t[-1]
    zoom = (t >= z0) & (t <= z1)
    early = t <= 3e-3
    suffix = "" if variation == "nominal" else " with parameter variations"

    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5))
    ax[0].plot(t[early], x[early, 0], lw=0.6)
    ax[0].set(title="The output of the drive axis" + suffix, ylabel="Output x", ylim=(-100, 100))
    ax[1].plot(t[zoom], rx[zoom], "--", label="setpoint")
    ax[1].plot(t[zoom], x[zoom, 0], lw=0.8, label="output")
    ax[1].set(title="The stabilized drive axis output", xlabel="Time (s)", ylabel="Output x",
              ylim=(-100, 100))
    ax[1].legend(loc="upper right")
    _save(fig, out / f"{tag}_drive.png")

    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5))
    ax[0].plot(t, x[:, 2], lw=0.5)
    ax[0].set(title="The output of the sense axis" + suffix, ylabel="Output y")
    ax[1].plot(t[zoom], x[zoom, 2], lw=0.8)
    ax[1].set(title="The stabilized sense axis output", xlabel="Time (s)", ylabel="Output y")
    _save(fig, out / f"{tag}_sense.png")

    om, omh = np.asarray(res.omega), np.asarray(res.omega_hat)
    late = t >= min(0.06, 0.6 * t[-1])
    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5))
    ax[0].plot(t, omh, lw=0.6)
    ax[0].set(title=f"The rotation rate estimation at frate = {frate} Hz" + suffix,
              ylabel="Omega (rad/s)", ylim=(-0.2, 0.2))
    ax[1].plot(t[late], om[late], label="actual Omega")
    ax[1].plot(t[late], omh[late], "--", label="estimated Omega")
    ax[1].set(title="The stabilized estimated Omega", xlabel="Time (s)", ylabel="Omega (rad/s)",
              ylim=(-0.15, 0.15))
    ax[1].legend(loc="upper right")
    _save(fig, out / f"{tag}_rate.png")

    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5))
    for i, name in enumerate(("drive", "sense")):
        ax[i].plot(t[early], u[early, i], lw=0.6)
        ax[i].set(title=f"The control signal of the {name} axis", ylabel=("ud", "us")[i],
                  ylim=(-110, 110))
    ax[1].set_xlabel("Time (s)")
    _save(fig, out / f"{tag}_controls.png")


def _save(fig, path):
    import matplotlib.pyplot as plt

    for a in fig.axes:
        a.grid(alpha=0.3)
    fig.tight_layout()
    files.atomic_savefig(fig, path, dpi=100)
    plt.close(fig)


def save_run(res, metrics, tag, out, *, with_figures=True):
    x = np.asarray(res.x)
    u = np.asarray(res.u)
    files.atomic_savez(out / f"{tag}.npz", t=np.asarray(res.t), x=x[:, 0], y=x[:, 2],
                     rx=np.asarray(res.rx), ud=u[:, 0], us=u[:, 1], omega=np.asarray(res.omega),
                     omega_hat=np.asarray(res.omega_hat))
    files.atomic_write_json(out / f"{tag}_metrics.json", metrics)
    if with_figures:
        figures(res, tag, metrics["frate"], metrics["variation"], out)


def _ms(t):
    return "never" if not np.isfinite(t) else f"{1e3 * t:.2f}"


def table(rows):
    lines = ["| f_rate | plant | noise | drive amp. err. after 1 ms (% of A) | amp. within 1 % "
             "from (ms) | sense residual (% of uncontrolled) | rate amp. err. (%) | rate lag "
             "(rad / ms) | rate peak inst. err. after 2.5 ms (%) | rate RMS err. (%) | max "
             "abs u after 1 ms |", "|---" * 11 + "|"]
    for r in rows:
        lines.append(
            f"| {r['frate']} Hz | {r['variation']} | {r['noise']} | "
            f"{r['drive_amp_err_pct']:.3f} | {_ms(r['drive_amp_within_1pct_from_s'])} | "
            f"{r['sense_residual_pct']:.4f} | {r['rate_amp_err_pct']:+.2f} | "
            f"{r['rate_lag_rad']:.3f} / {r['rate_lag_ms']:.3f} | {r['rate_peak_err_pct']:.2f} | "
            f"{r['rate_rms_err_pct']:.2f} | {max(r['u_peak_after_1ms']):.1f} |")
    lines += ["", "Dissertation: drive " + CLAIMS["drive"] + "; sense " + CLAIMS["sense"]
              + "; rate " + CLAIMS["rate"] + ".", ""]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frate", type=int, choices=FRATES, default=50)
    ap.add_argument("--variation", choices=VARIATIONS, default="nominal")
    ap.add_argument("--noise", choices=NOISES, default="literal")
    ap.add_argument("--all", action="store_true", help="all six f_rate x variation runs")
    ap.add_argument("--dt", type=float, default=1e-7)
    ap.add_argument("--t-final", type=float, default=0.1)
    ap.add_argument("--save-every", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--estimator", default=None, metavar="RESULT_JSON",
                    help="a tuned estimator: the result.json of `jadrc autotune "
                    "tuning/mems_rate.toml` (default: the dissertation's)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--out", default="out/mems_gyro")
    args = ap.parse_args(argv)
    out = Path(args.out)
    combos = ([(f, v) for v in VARIATIONS for f in FRATES] if args.all
              else [(args.frate, args.variation)])
    ctrl = est = None
    prefix = ""
    if args.estimator is not None:
        from jadrc.apps.gyro.tune import build

        values = json.loads(Path(args.estimator).read_text())["estimator"]
        ctrl, est = build(values, args.dt)
        prefix = "tuned_"
    rows = []
    for f, v in combos:
        res, m = run(f, v, noise=args.noise, dt=args.dt, t_final=args.t_final,
                     save_every=args.save_every, seed=args.seed, estimator=est, controller=ctrl)
        tag = f"{prefix}{v}_{f}hz"
        save_run(res, m, tag, out, with_figures=not args.no_figures)
        rows.append(m)
        print(f"{tag}: drive amp err {m['drive_amp_err_pct']:.3f} % (within 1 % from "
              f"{_ms(m['drive_amp_within_1pct_from_s'])} ms), sense residual "
              f"{m['sense_residual_pct']:.4f} %, rate amp err {m['rate_amp_err_pct']:+.2f} %, lag "
              f"{m['rate_lag_rad']:.3f} rad, peak inst. err {m['rate_peak_err_pct']:.2f} %, RMS "
              f"{m['rate_rms_err_pct']:.2f} % ({m['steps']} steps in {m['wall_s']:.1f} s)")
    if args.all:
        files.atomic_write_json(out / "metrics.json", rows)
        files.atomic_write_text(out / "metrics.md", table(rows))
        print(table(rows))
    print(f"wrote {out}/ ; dissertation: {json.dumps(CLAIMS)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

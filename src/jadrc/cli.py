"""Command line: thin wrappers over the public API.  ``jadrc --help`` lists the commands.

Exit codes: 0 success, 2 bad input (one line on stderr, no traceback), 3 the simulation
diverged (outputs are still written, with the divergence recorded), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(EXIT_BAD_INPUT, f"jadrc: error: {message}\n")


def _metrics_dict(metrics):
    import numpy as np

    out = {}
    for name in metrics.__dataclass_fields__:
        v = np.asarray(getattr(metrics, name))
        out[name] = v.item() if v.ndim == 0 else v.tolist()
    return out


def cmd_simulate(args) -> int:
    import numpy as np

    from . import _io
    from .simulate import simulate
    from .spec import load_spec

    spec = load_spec(args.spec)
    t0 = time.perf_counter()
    res = simulate(spec.plant, spec.controller, **spec.sim_kwargs)
    res.metrics.ise.block_until_ready()
    wall = time.perf_counter() - t0
    out = Path(args.out)
    arrays = {k: np.asarray(getattr(res, k)) for k in
              ("t", "y", "y_meas", "u", "r", "x", "xhat", "f", "ext", "w")}
    _io.atomic_savez(out / "trajectories.npz", **arrays)
    m = _metrics_dict(res.metrics)
    _io.atomic_write_json(out / "metrics.json", {"spec": spec.source, "metrics": m,
                                                 "wall_s": wall})
    if not args.no_figures:
        from . import plotting

        figs = [("response.png", plotting.plot_response)]
        if getattr(spec.controller, "form", "positional") in ("positional", "incremental"):
            # the error-based form estimates y - r, the transfer-function form has no estimate
            figs.append(("estimation_errors.png", plotting.plot_estimation_errors))
        orders = getattr(spec.controller, "orders", None)
        for name, fn in figs:
            kw = {"orders": orders} if fn is plotting.plot_estimation_errors else {}
            fig = fn({"LADRC" if orders is None else "DDC": res},
                     title=spec.raw.get("description", spec.source), **kw)
            _io.atomic_savefig(fig, out / name, dpi=110)
            plotting.close(fig)
    print(f"jadrc simulate: {spec.source}: {len(arrays['t'])} samples in {wall:.2f} s; "
          f"ISE {m['ise']}, IAE {m['iae']}, peak |u| {m['peak_u']}; wrote {out}/")
    if m["diverged"]:
        print(f"jadrc: simulation DIVERGED at t = {m['t_diverged']:.4g} s (state frozen from "
              f"there; metrics cover the run up to then)", file=sys.stderr)
        return EXIT_DIVERGED
    return 0


def cmd_identify(args) -> int:
    import math

    from . import _io
    from .design import identify_step, load_step_csv, wc_from_settling_time, wo_from_ratio

    t, u, y = load_step_csv(args.data)
    model = identify_step(t, u, y, args.order, delay=not args.no_delay)
    print(f"jadrc identify: {args.data}: {t.size} samples, step of {model.step_size:g} at "
          f"t = {model.step_time:g}")
    print(f"  model  K exp(-L s) / (T s + 1)^{model.order}:  K = {model.gain:.6g}, "
          f"T = {model.time_constant:.6g}, L = {model.delay:.6g}  (fit {model.fit_fraction:.1%},"
          f" rms residual {model.rms_residual:.3g})")
    print(f"  b0 = K / T^{model.order} = {model.b0:.6g}")
    result = {"data": str(args.data), "order": model.order, "b0": model.b0, "K": model.gain,
              "T": model.time_constant, "L": model.delay, "step_time": model.step_time,
              "step_size": model.step_size, "rms_residual": model.rms_residual,
              "fit_fraction": model.fit_fraction}
    ts = args.settling_time
    if ts is None:  # a closed loop about 3x faster than the fitted open loop's rise
        ts = 2.0 * model.order * model.time_constant + 4.0 * model.delay
    wc = wc_from_settling_time(ts, model.order)
    wo = wo_from_ratio(wc, args.wo_ratio)
    result.update(settling_time=ts, wc=wc, wo=wo)
    block = (f"[controller]\norder = {model.order}\nb0 = {model.b0:.6g}\nwc = {wc:.6g}"
             f"   # settling time {ts:.4g} s (2 % band)\nwo = {wo:.6g}   # {args.wo_ratio:g} x wc")
    if model.delay > 0 and math.isfinite(model.delay):
        block += (f"\n# the fit found a dead time of {model.delay:.4g} s: consider "
                  f"input_delay (plant and controller) or a slower wc")
    print("suggested spec table:\n" + block)
    if args.out:
        out = Path(args.out)
        _io.atomic_write_json(out / "identify.json", result)
        _io.atomic_write_text(out / "controller.toml", block + "\n")
        if not args.no_figures:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            fig, ax = plt.subplots(figsize=(7, 3.5))
            ax.plot(t, y, label="measured y")
            ax.plot(t, model.level + model.response(t), "--", label=f"fitted PT{model.order}")
            ax.set_xlabel("t")
            ax.legend()
            ax.grid(alpha=0.3)
            fig.tight_layout()
            _io.atomic_savefig(fig, out / "fit.png", dpi=110)
            plt.close(fig)
        print(f"wrote {out}/")
    return 0


def _report_md(spec, res, problem) -> str:
    names = res.names
    rows = [("final (gradient, " + problem.cfg.optimizer + ")", res.final, res.simulations),
            ("initial", res.initial, problem.sims_per_eval)]
    rows += [(k, v, v.get("simulations", "")) for k, v in res.baselines.items()
             if k != "initial"]
    lines = [f"# jadrc autotune report: {spec.source}", "",
             f"Objective: {problem.cfg.cost.tracking.upper()} of the noise-free loop x "
             f"{problem.cfg.cost.tracking_weight:g} + noise-induced control "
             f"{problem.cfg.cost.noise_measure} x {problem.cfg.cost.noise_weight:g} + effort x "
             f"{problem.cfg.cost.effort_weight:g}; aggregate {problem.cfg.robust.aggregate} over "
             f"{problem.S} plant(s); diverged runs cost {problem.cfg.cost.diverged_penalty:g}.",
             f"Gradient mode: {res.mode}; wall time {res.wall_s:.1f} s; "
             f"{'INTERRUPTED, best so far; ' if res.interrupted else ''}"
             f"{len(res.history)} iterations.", "",
             "| method | " + " | ".join(names) + " | objective | tracking | noise | diverged runs "
             "| simulations |",
             "|---" * (len(names) + 6) + "|"]
    for name, d, n in rows:
        vals = " | ".join(f"{d['params'][k]:.4g}" for k in names)
        lines.append(f"| {name} | {vals} | {d['cost']:.6g} | {d['tracking']:.5g} | "
                     f"{d['noise']:.4g} | {d['diverged_runs']} | {n} |")
    best_base = min((v["cost"] for k, v in res.baselines.items()), default=float("inf"))
    verdict = ("the gradient run is best" if res.final["cost"] < best_base
               else "a baseline is as good or better")
    lines += ["", f"Final objective {res.final['cost']:.6g}; best baseline {best_base:.6g}: "
              f"{verdict}."]
    if "hand_tuned" in res.baselines:
        h = res.baselines["hand_tuned"]
        better = (res.final["tracking"] < h["tracking"]) and (res.final["noise"] <= h["noise"])
        verdict = "lower tracking error at lower noise" if better else "not dominating"
        lines.append(f"Against the hand tuning: tracking {res.final['tracking']:.5g} vs "
                     f"{h['tracking']:.5g}, noise-induced control {res.final['noise']:.4g} vs "
                     f"{h['noise']:.4g}: {verdict}.")
    lines += ["", "Figures: loss.png, responses.png, tradeoff.png.", ""]
    return "\n".join(lines)


def _is_rate_spec(path) -> bool:
    import tomllib

    from .gyro_tune import is_rate_spec

    try:
        return is_rate_spec(tomllib.loads(Path(path).read_text()))
    except (OSError, tomllib.TOMLDecodeError):
        return False  # load_spec reports it


def _rate_report_md(res) -> str:
    lines = [f"# jadrc autotune report: {res['spec']} (MEMS rate estimator)", "",
             "Objective: mean over the runs of the mean-square instantaneous rate error after "
             f"t_rate; {res['iterations']} iterations in {res['wall_s']:.1f} s.", "",
             "| estimator | filter | " + " | ".join(res["params"]) + " | objective | mean RMS "
             "err. (%) | max peak err. (%) | diverged runs |",
             "|---" * (len(res["params"]) + 6) + "|"]
    est = res["estimator"]
    structure = f"{est['stages']} stages" + (" + notch" if est.get("notch") else "")
    rows = [("dissertation", "2 stages", res["dissertation_params"], res["dissertation"]),
            ("initial", structure, res["initial_params"], res["initial"]),
            ("tuned", structure, res["final_params"], res["final"])]
    for name, filt, params, summ in rows:
        vals = " | ".join(f"{params.get(k, float('nan')):.4g}" for k in res["params"])
        lines.append(f"| {name} | {filt} | {vals} | {summ['objective']:.4g} | "
                     f"{summ['mean_rms_err_pct']:.3f} | {summ['max_peak_err_pct']:.3f} | "
                     f"{summ['diverged_runs']} |")
    lines += ["", "Per run (tuned | dissertation): RMS / peak instantaneous error in % of the "
              "rate amplitude.", "", "| f_rate | plant | tuned RMS | tuned peak | diss. RMS | "
              "diss. peak |", "|---|---|---|---|---|---|"]
    for a, b in zip(res["final"]["runs"], res["dissertation"]["runs"]):
        lines.append(f"| {a['frate']:g} Hz | {a['plant']} | {a['rate_rms_err_pct']:.3f} | "
                     f"{a['rate_peak_err_pct']:.3f} | {b['rate_rms_err_pct']:.3f} | "
                     f"{b['rate_peak_err_pct']:.3f} |")
    lines += ["", "lead is in units of tau.  Figures: loss.png, rate.png.", ""]
    return "\n".join(lines)


def cmd_autotune_rate(args) -> int:
    import numpy as np

    from . import _io, gyro
    from .gyro_tune import RateProblem, autotune_rate, load_rate_spec

    spec = load_rate_spec(args.spec)
    if args.iterations is not None:
        if args.iterations < 0:
            raise ValueError(f"--iterations must be >= 0, got {args.iterations}")
        spec.iterations = args.iterations
    if args.seed is not None:
        spec.seed = args.seed
    problem = RateProblem(spec)
    res = autotune_rate(spec, progress=not args.quiet, problem=problem)
    out = Path(args.out)
    _io.atomic_write_json(out / "result.json", res)
    if not args.no_figures:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from .plants import MEMSGyro

        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.semilogy([h["cost"] if h["cost"] is not None else float("nan")
                     for h in res["history"]], marker=".")
        ax.set(xlabel="iteration", ylabel="mean-square rate error (rad/s)^2")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        _io.atomic_savefig(fig, out / "loss.png", dpi=110)
        plt.close(fig)
        f_hi = max(spec.frates)
        plant = MEMSGyro.perturbed(f_rate=f_hi) if "perturbed" in spec.plants else \
            MEMSGyro(f_rate=f_hi)
        fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        for name, e in (("dissertation", res["dissertation_params"]),
                        ("tuned", res["estimator"])):
            ctrl, est = problem.build({**res["estimator"], **e})
            r = gyro.simulate_gyro(plant, ctrl, est, t_final=spec.t_final, noise=problem.noise,
                                   key=problem.keys[0], save_every=10, t_rate=spec.t_rate)
            t = np.asarray(r.t)
            if name == "dissertation":
                ax.plot(t * 1e3, np.asarray(r.omega), "k", lw=1.2, label="actual")
            ax.plot(t * 1e3, np.asarray(r.omega_hat), lw=0.8, label=f"estimate, {name}")
            late = t >= spec.t_rate
            ax2.plot(t[late] * 1e3, np.asarray(r.omega_hat - r.omega)[late], lw=0.8, label=name)
        ax.set(ylabel="Omega (rad/s)",
               title=f"{f_hi:g} Hz, {'perturbed' if 'perturbed' in spec.plants else 'nominal'}"
               " plant")
        ax2.set(xlabel="time (ms)", ylabel="estimate - actual (rad/s)")
        for a in (ax, ax2):
            a.legend(fontsize=8)
            a.grid(alpha=0.3)
        fig.tight_layout()
        _io.atomic_savefig(fig, out / "rate.png", dpi=110)
        plt.close(fig)
    _io.atomic_write_text(out / "report.md", _rate_report_md(res))
    d, f = res["dissertation"], res["final"]
    print(f"jadrc autotune: {spec.source}: mean-square rate error {res['initial_cost']:.4g} -> "
          f"{res['final_cost']:.4g} with "
          f"{', '.join(f'{k}={v:.4g}' for k, v in res['final_params'].items())}; mean RMS error "
          f"{d['mean_rms_err_pct']:.3f} % (dissertation) -> {f['mean_rms_err_pct']:.3f} %, max "
          f"peak {d['max_peak_err_pct']:.3f} % -> {f['max_peak_err_pct']:.3f} % "
          f"({res['wall_s']:.1f} s){' [interrupted]' if res['interrupted'] else ''}; wrote {out}/")
    return 130 if res["interrupted"] else 0


def cmd_autotune(args) -> int:
    import numpy as np

    from . import _io, plotting
    from .simulate import simulate
    from .spec import load_spec
    from .tuning import Problem, autotune

    if args.spec is not None and _is_rate_spec(args.spec):
        return cmd_autotune_rate(args)
    spec = load_spec(args.spec)
    if spec.tune is None:
        raise ValueError(f"spec: {spec.source} has no [tune] table (see jadrc autotune --help)")
    if args.iterations is not None:
        spec.tune.iterations = args.iterations
    if args.seed is not None:
        spec.tune.seed = args.seed
    res = autotune(spec, progress=not args.quiet, baselines=not args.no_baselines)
    problem = Problem(spec)
    out = Path(args.out)
    _io.atomic_write_json(out / "result.json", res.as_json())
    if not args.no_figures:
        fig = plotting.plot_loss(res)
        _io.atomic_savefig(fig, out / "loss.png", dpi=110)
        plotting.close(fig)
        fig = plotting.plot_tradeoff(res, skip_cost=problem.cfg.cost.diverged_penalty)
        _io.atomic_savefig(fig, out / "tradeoff.png", dpi=110)
        plotting.close(fig)
        runs = {"initial": res.initial["params"], "final": res.final["params"]}
        for k, v in res.baselines.items():
            if k != "initial" and v["diverged_runs"] == 0 and (
                    k == "hand_tuned" or k.startswith("rule") or k == "nelder_mead"):
                runs[k] = v["params"]
        sims = {}
        for name, params in runs.items():
            theta = np.asarray(problem.z_of(params))
            ctrl = problem.controller(np.exp(theta))
            sims[name] = simulate(spec.plant, ctrl, **spec.sim_kwargs)
        fig = plotting.plot_response(sims, title="nominal plant, scenario noise on")
        _io.atomic_savefig(fig, out / "responses.png", dpi=110)
        plotting.close(fig)
    _io.atomic_write_text(out / "report.md", _report_md(spec, res, problem))
    f, i = res.final, res.initial
    print(f"jadrc autotune: {spec.source}: objective {i['cost']:.6g} -> {f['cost']:.6g} with "
          f"{', '.join(f'{k}={v:.4g}' for k, v in f['params'].items())} "
          f"({res.simulations} simulations, {res.wall_s:.1f} s)"
          f"{' [interrupted]' if res.interrupted else ''}; wrote {out}/")
    for k, b in res.baselines.items():
        print(f"  baseline {k:<16} objective {b['cost']:.6g}  ({b.get('simulations', '')} sims)")
    return 130 if res.interrupted else 0


def _setup_devices(args):
    """Expose the CPU cores as JAX devices and join a multi-process run; before JAX starts."""
    import os

    import jax

    n = args.host_devices if args.host_devices is not None else (os.cpu_count() or 1)
    if n < 1:
        raise ValueError(f"--host-devices must be >= 1, got {n}")
    jax.config.update("jax_num_cpu_devices", n)
    if args.coordinator is not None:
        if args.num_processes is None or args.process_id is None:
            raise ValueError("--coordinator needs --num-processes and --process-id")
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=args.coordinator,
                                   num_processes=args.num_processes, process_id=args.process_id)


class _Progress:
    """A one-line progress bar over chunks on stderr."""

    def __init__(self, enabled):
        self.enabled = enabled == "always" or (bool(enabled) and sys.stderr.isatty())

    def __call__(self, done, total, elapsed):
        if not self.enabled:
            return
        width = 30
        full = int(width * done / max(total, 1))
        rate = f"{elapsed / done * (total - done):.1f} s left" if done else ""
        sys.stderr.write(f"\r  [{'#' * full}{'.' * (width - full)}] {done}/{total} chunks "
                         f"{elapsed:.1f} s {rate}   ")
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def cmd_sweep(args) -> int:
    _setup_devices(args)
    import jax
    import numpy as np

    from . import _io
    from . import sweep as sw
    from .spec import load_spec

    spec = load_spec(args.spec)
    if spec.sweep is None:
        raise ValueError(f"spec: {spec.source} has no [sweep] table (see jadrc sweep --help)")
    cfg = spec.sweep
    if args.chunk is not None:
        if args.chunk < 1:
            raise ValueError(f"--chunk must be >= 1, got {args.chunk}")
        cfg.chunk = args.chunk
    main_proc = jax.process_index() == 0
    if main_proc and not args.quiet:
        print(f"jadrc sweep: {spec.source}: {cfg.size} variations over "
              f"{', '.join(cfg.names)} on {jax.device_count()} {jax.default_backend()} "
              f"device(s)", file=sys.stderr)
    res = sw.run_sweep(spec, cfg, devices=args.devices,
                       progress=_Progress("always" if args.progress else not args.quiet)
                       if main_proc else None)
    summary = sw.summarize(res)
    summary["spec"] = spec.source
    out = Path(args.out)
    if main_proc:
        if not args.no_csv:
            _io.atomic_write_text(out / "variations.csv", sw.csv_text(res))
        _io.atomic_write_json(out / "summary.json", summary)
        k = cfg.trajectories
        if k > 0:
            best, worst = sw.rank(res, k)
            idx = np.concatenate([best, worst]).astype(int)
            if idx.size:
                sims = sw.trajectories(spec, res, idx)
                _io.atomic_savez(out / "trajectories.npz", index=idx, n_best=len(best),
                                 t=np.asarray(sims.t)[0], y=np.asarray(sims.y),
                                 u=np.asarray(sims.u), r=np.asarray(sims.r),
                                 **{f"param_{n}": res.params[n][idx] for n in res.params})
        if not args.no_figures:
            from . import plotting

            title = spec.raw.get("description", spec.source)
            for a, b in cfg.heatmaps:
                va, vb, rate, med = sw.grid_map(res, a, b, cfg.rank_by)
                fig = plotting.plot_heatmap(va, vb, rate, med, a, b, cfg.rank_by,
                                            (cfg.grid_scale[a], cfg.grid_scale[b]), title)
                _io.atomic_savefig(fig, out / f"heatmap_{a}_{b}.png", dpi=110)
                plotting.close(fig)
            stable = ~res.unstable
            if stable.any():
                fig = plotting.plot_histograms(res.metrics, stable)
                _io.atomic_savefig(fig, out / "histograms.png", dpi=110)
                plotting.close(fig)
            if k > 0 and idx.size:
                fig = plotting.plot_extremes(sims, best, worst, res.params, title)
                _io.atomic_savefig(fig, out / "extremes.png", dpi=110)
                plotting.close(fig)
        th = summary["throughput"]
        print(f"jadrc sweep: {res.size} variations, {summary['success_rate']:.1%} stable "
              f"({summary['diverged']} diverged, {summary['unstable_not_diverged']} failed "
              f"without diverging), {summary['settled_rate']:.1%} settled by "
              f"{cfg.settle_by:g} T; "
              f"{th['wall_s']:.2f} s + {th['compile_s']:.1f} s compile on {res.devices} "
              f"device(s): {th['plant_steps_per_s']:.3g} plant-steps/s; wrote {out}/")
    return 0


def cmd_show_spec(args) -> int:
    from .spec import default_spec_text

    sys.stdout.write(default_spec_text())
    return 0


def build_parser():
    from .spec import describe_schema

    p = _Parser(prog="jadrc", description="Differentiable active disturbance rejection control "
                "(ADRC) in JAX: simulate, tune and sweep ADRC loops.",
                epilog="Exit codes: 0 ok, 2 bad input, 3 simulation diverged.")
    p.add_argument("--version", action="version", version=_version())
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    s = sub.add_parser(
        "simulate", help="simulate a closed loop from a TOML spec",
        description="Simulate the closed loop of a TOML spec (default: the embedded spec, "
        "see `jadrc show-spec`) and write trajectories.npz, metrics.json and figures to --out.",
        epilog="Spec keys:\n" + describe_schema(), formatter_class=argparse.RawTextHelpFormatter)
    s.add_argument("spec", nargs="?", default=None, help="TOML spec (default: embedded)")
    s.add_argument("--out", default="out", help="output directory (default: ./out)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.set_defaults(func=cmd_simulate)
    from . import gyro_tune as gt
    from ._schema import format_keys
    from .tuning import BASELINE_KEYS, COST_KEYS, ROBUST_KEYS, TUNE_KEYS, VARY_KEYS

    tune_help = "\n".join([
        "The spec is a `jadrc simulate` spec plus a [tune] table (see `jadrc show-spec`).",
        format_keys("[tune]", TUNE_KEYS),
        "[tune.bounds]       name = [low, high] per tuned parameter (default: init/10..init*10)",
        "[tune.init]         name = value (default: the [controller] value)",
        "[[tune.constraints]] num = \"wo\", den = \"wc\", min_ratio = 3.0   (num >= min_ratio den)",
        format_keys("[tune.cost]", COST_KEYS),
        format_keys("[tune.robust]", ROBUST_KEYS),
        format_keys("[tune.robust.vary.<plant parameter>]", VARY_KEYS),
        format_keys("[tune.baselines]", BASELINE_KEYS),
        "Outputs in --out: result.json, report.md, loss.png, responses.png, tradeoff.png.",
        "A spec with a [gyro] table tunes the MEMS gyroscope's rate estimator instead",
        "(tuning/mems_rate.toml; outputs result.json, report.md, loss.png, rate.png; the",
        "dissertation's estimator is the baseline):",
        format_keys("[gyro]  (also plants = [\"nominal\", \"perturbed\"])", gt.GYRO_KEYS),
        format_keys("[gyro.noise]", gt.NOISE_KEYS),
        format_keys("[gyro.estimator]  (default: the dissertation's estimator)", gt.EST_KEYS),
        format_keys(f"[tune]  (params: any of {', '.join(gt.PARAMS)}; [tune.bounds] name = "
                    "[low, high])", gt.TUNE_KEYS),
        "Exit codes: 0 ok, 2 bad input, 130 interrupted (best result so far written)."])
    a = sub.add_parser(
        "autotune", help="tune ADRC parameters by gradients through the closed loop",
        description="Tune the controller of a TOML spec (default: the embedded spec) by "
        "gradients of the objective through the simulated closed loop, with baselines on the "
        "same objective.", epilog=tune_help, formatter_class=argparse.RawTextHelpFormatter)
    a.add_argument("spec", nargs="?", default=None, help="TOML spec (default: embedded)")
    a.add_argument("--out", default="out", help="output directory (default: ./out)")
    a.add_argument("--iterations", type=int, default=None, help="override tune.iterations")
    a.add_argument("--seed", type=int, default=None, help="override tune.seed")
    a.add_argument("--no-baselines", action="store_true", help="skip the baselines")
    a.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    a.add_argument("--quiet", action="store_true", help="no progress bar")
    a.set_defaults(func=cmd_autotune)
    from .sweep import GRID_KEYS, RANDOM_KEYS, SWEEP_KEYS

    sweep_help = "\n".join([
        "The spec is a `jadrc simulate` spec plus a [sweep] table.  Axes name a scalar of the",
        "scenario: plant.<parameter>, controller.<wc|wo|b0|u_min|u_max>, controller.wo_ratio",
        "(wo = ratio wc), controller.b0_scale (b0 = scale x spec b0), reference.<field>,",
        "disturbance.<field>, noise.<std|psd>.  Variations: the cartesian product of the grid",
        "axes, each point crossed with `samples` Monte Carlo draws of the random axes.",
        format_keys("[sweep]", SWEEP_KEYS),
        format_keys('[sweep.grid] "<axis>" = {one of}', GRID_KEYS),
        format_keys('[sweep.random] "<axis>" = {...}', RANDOM_KEYS),
        "Outputs in --out: variations.csv (one row per variation), summary.json, heatmap_*.png,",
        "histograms.png, trajectories.npz and extremes.png (k best and k worst).",
        "Multi-host: run one process per host with --coordinator HOST:PORT --num-processes N",
        "--process-id I (jax.distributed); every process computes its share, process 0 writes."])
    w = sub.add_parser(
        "sweep", help="vectorized robustness study over parameter variations",
        description="Simulate every variation of the [sweep] table of a TOML spec (vmapped, "
        "chunked, sharded over the devices) and summarize stability and performance.",
        epilog=sweep_help, formatter_class=argparse.RawTextHelpFormatter)
    w.add_argument("spec", help="TOML spec with a [sweep] table")
    w.add_argument("--out", default="out", help="output directory (default: ./out)")
    w.add_argument("--chunk", type=int, default=None, help="variations per chunk (default: auto)")
    w.add_argument("--devices", type=int, default=None, help="local devices to use (default all)")
    w.add_argument("--host-devices", type=int, default=None,
                   help="CPU devices to expose (default: the number of cores)")
    w.add_argument("--coordinator", default=None, help="jax.distributed coordinator HOST:PORT")
    w.add_argument("--num-processes", type=int, default=None)
    w.add_argument("--process-id", type=int, default=None)
    w.add_argument("--no-csv", action="store_true", help="skip variations.csv")
    w.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    w.add_argument("--progress", action="store_true", help="progress bar even when not a tty")
    w.add_argument("--quiet", action="store_true", help="no progress output")
    w.set_defaults(func=cmd_sweep)
    d = sub.add_parser(
        "identify", help="b0 (and a starting tuning) from a measured step response CSV",
        description="Fit K exp(-L s)/(T s + 1)^n to a step response (CSV with columns t, u, y) "
        "and print b0 = K/T^n with a suggested [controller] table (wc from a settling time, "
        "wo from a ratio).")
    d.add_argument("data", help="CSV with a header naming t (or time), u and y")
    d.add_argument("--order", type=int, default=2, help="ADRC order n (default 2)")
    d.add_argument("--no-delay", action="store_true", help="fit without a dead time")
    d.add_argument("--settling-time", type=float, default=None,
                   help="desired closed-loop settling time, s (default: from the fit)")
    d.add_argument("--wo-ratio", type=float, default=5.0, help="wo / wc (default 5)")
    d.add_argument("--out", default=None, help="also write identify.json, controller.toml, fit.png")
    d.add_argument("--no-figures", action="store_true", help="skip fit.png")
    d.set_defaults(func=cmd_identify)
    sp = sub.add_parser("show-spec", help="print the embedded default spec")
    sp.set_defaults(func=cmd_show_spec)
    return p


def _version():
    from . import __version__

    return f"jadrc {__version__}"


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return args.func(args)
    except ValueError as e:  # SpecError and construction errors
        print(f"jadrc: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as e:
        print(f"jadrc: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("jadrc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

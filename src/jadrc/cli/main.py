"""Command line: thin wrappers over the public API.  ``jadrc --help`` lists the commands.

Exit codes: 0 success, 2 bad input (one line on stderr, no traceback), 3 the simulation
diverged (outputs are still written, with the divergence recorded), 4 the work ran but its
answer is not usable (autotune: every run diverged; identify: a poor fit), 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

from ..io.interrupt import requested, sigint_remembered
from ._common import EXIT_BAD_INPUT


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(EXIT_BAD_INPUT, f"jadrc: error: {message}\n")


def _show_spec(args) -> int:
    from ..config.spec import default_spec_text

    sys.stdout.write(default_spec_text())
    return 0


def key_tables() -> dict[str, list[tuple[str, dict]]]:
    """The spec key tables that ``jadrc simulate|autotune|sweep --help`` list, per command, as
    ``(header, {key: (kind, default, meaning)})`` (the documentation's key reference is
    generated from them)."""
    from ..apps.gyro import tune as gt
    from ..config.spec import schema_tables
    from ..sweep.config import GRID_KEYS, RANDOM_KEYS, SWEEP_KEYS
    from ..tune.config import (
        BASELINE_KEYS,
        COST_KEYS,
        ROBUST_KEYS,
        ROBUSTNESS_KEYS,
        TUNE_KEYS,
        VARY_KEYS,
    )

    return {
        "simulate": schema_tables(),
        "autotune": [
            ("[tune]", TUNE_KEYS),
            ("[tune.cost]", COST_KEYS),
            ("[tune.robust]", ROBUST_KEYS),
            ("[tune.robust.vary.<plant parameter>]", VARY_KEYS),
            ("[tune.baselines]", BASELINE_KEYS),
            ("[tune.robustness]  (enforced, worst case over the batch)", ROBUSTNESS_KEYS),
            ("[gyro]  (also plants = [\"nominal\", \"perturbed\"])", gt.GYRO_KEYS),
            ("[gyro.noise]", gt.NOISE_KEYS),
            ("[gyro.estimator]  (default: the dissertation's estimator)", gt.EST_KEYS),
            (f"[tune]  (params: any of {', '.join(gt.PARAMS)}; [tune.bounds] name = "
             "[low, high])", gt.TUNE_KEYS)],
        "sweep": [
            ("[sweep]", SWEEP_KEYS),
            ('[sweep.grid] "<axis>" = {one of}', GRID_KEYS),
            ('[sweep.random] "<axis>" = {...}', RANDOM_KEYS)],
    }


def build_parser():
    from .._schema import format_keys
    from . import autotune, export, identify, simulate, sweep

    tables = key_tables()

    def keys_of(command):
        return [format_keys(h, k) for h, k in tables[command]]

    p = _Parser(prog="jadrc", description="Differentiable active disturbance rejection control "
                "(ADRC) in JAX: simulate, tune and sweep ADRC loops.",
                epilog="Exit codes: 0 ok, 2 bad input, 3 simulation diverged, 4 no usable answer "
                "(autotune: every run diverged; identify: poor fit), 130 interrupted.")
    p.add_argument("--version", action="version", version=_version())
    p.add_argument("--no-cache", action="store_true",
                   help="do not use the persistent XLA compilation cache (also JADRC_NO_CACHE=1)")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    s = sub.add_parser(
        "simulate", help="simulate a closed loop from a TOML spec",
        description="Simulate the closed loop of a TOML spec (default: the embedded spec, "
        "see `jadrc show-spec`) and write trajectories.npz, metrics.json and figures to --out.",
        epilog="Spec keys:\n" + "\n".join(keys_of("simulate")),
        formatter_class=argparse.RawTextHelpFormatter)
    s.add_argument("spec", nargs="?", default=None, help="TOML spec (default: embedded)")
    s.add_argument("--out", default="out", help="output directory (default: ./out)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    s.add_argument("--scenario", default=None, metavar="NAME",
                   help="which scenario of a [[scenario]] list to run (default: the first)")
    s.set_defaults(func=simulate.run)

    tune_help = "\n".join([
        "The spec is a `jadrc simulate` spec plus a [tune] table (see `jadrc show-spec`).",
        *keys_of("autotune")[:1],
        "[tune.bounds]       name = [low, high] per tuned parameter (default: init/10..init*10)",
        "[tune.init]         name = value (default: the [controller] value)",
        "[[tune.constraints]] num = \"wo\", den = \"wc\", min_ratio = 3.0   (num >= min_ratio den)",
        *keys_of("autotune")[1:6],
        "Outputs in --out: result.json, report.md, loss.png, responses.png, tradeoff.png,",
        "robustness.png (Ms, margins and noise gain of every point are in result.json).",
        "A spec with a [gyro] table tunes the MEMS gyroscope's rate estimator instead",
        "(tuning/mems_rate.toml; outputs result.json, report.md, loss.png, rate.png; the",
        "dissertation's estimator is the baseline):",
        *keys_of("autotune")[6:],
        "Exit codes: 0 ok, 2 bad input, 4 no usable tuning (every run of the result diverged, or a",
        "[tune.robustness] constraint not met: the least-violating point is written),",
        "130 interrupted (best result so far written; beside, as result.interrupted.json etc.,",
        "when --out holds a complete earlier result)."])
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
    g = a.add_argument_group(
        "from a step test", "jadrc autotune --from-step DATA.csv: identify a process model "
        "(as jadrc identify), write spec.toml (process plant, LADRC with b0 from the model and "
        "tuned, setpoint and load steps, the record's noise, a robust batch over the model's "
        "uncertainty, the Ms constraint) with identify.json and fit.png into --out, then tune")
    g.add_argument("--from-step", default=None, metavar="DATA.csv",
                   help="a step-test CSV (instead of a spec)")
    g.add_argument("--ms", type=float, default=1.7, help="sensitivity peak bound (default 1.7)")
    g.add_argument("--order", default="auto",
                   help="LADRC order: auto (1, which tunes better on process models), 1 or 2")
    g.add_argument("--model", default="auto",
                   choices=("auto", "fopdt", "sopdt", "ipdt"), help="process model (default "
                   "auto: lowest BIC)")
    g.add_argument("--u-range", default=None, metavar="LO,HI",
                   help="the actuator's range in the record's input units, e.g. 0,100 (default: "
                   "the record's own input range, with a warning); the tuning saturates there "
                   "and jadrc export writes it as the absolute limits")
    g.add_argument("--sample-time", type=float, default=None,
                   help="controller sample time, s (default: the record's)")
    g.add_argument("--robust-samples", type=int, default=4,
                   help="plants in the robust batch over the model's uncertainty (default 4; "
                   "1: the nominal model only)")
    g.add_argument("--dt", type=float, default=None,
                   help="the record's sample time when its time column is a sample index")
    g.add_argument("--columns", default=None, help="t,u,y column names or 1-based numbers")
    g.add_argument("--accept", action="store_true", help="tune from a poor fit anyway")
    a.set_defaults(func=autotune.run)

    sweep_help = "\n".join([
        "The spec is a `jadrc simulate` spec plus a [sweep] table.  Axes name a scalar of the",
        "scenario: plant.<parameter>, controller.<wc|wo|b0|u_min|u_max>, controller.wo_ratio",
        "(wo = ratio wc), controller.b0_scale (b0 = scale x spec b0), reference.<field>,",
        "disturbance.<field>, noise.<std|psd>.  Variations: the cartesian product of the grid",
        "axes, each point crossed with `samples` Monte Carlo draws of the random axes.",
        *keys_of("sweep"),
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
    w.set_defaults(func=sweep.run)
    d = sub.add_parser(
        "identify", help="fit a process model with dead time to a step-test CSV (b0, tuning)",
        description="Fit first- and second-order models with dead time and an integrating "
        "model to a recorded test (CSV with t, u, y; the fit simulates the recorded input, "
        "which need not be a clean step), choose one by BIC, report the parameters with "
        "standard errors and print b0 with a suggested [controller] table.  Relay tests and "
        "closed-loop records are out of scope (open the loop for the test).")
    d.add_argument("data", help="CSV: a header naming t (or time), u and y, or no header "
                   "(columns t, u, y; or u, y with --dt)")
    d.add_argument("--model", default="auto",
                   choices=("auto", "fopdt", "sopdt", "ipdt", "pt1", "pt2", "pt3", "pt4"),
                   help="candidate model (default auto: fopdt, sopdt, ipdt, lowest BIC)")
    d.add_argument("--order", type=int, default=None,
                   help="LADRC order of the suggestion (default: from the model); alone, "
                   "it also fits the PTn model K e^(-Ls)/(Ts+1)^n of earlier versions")
    d.add_argument("--dt", type=float, default=None,
                   help="sample time, s, when the time column is a sample index or absent")
    d.add_argument("--columns", default=None,
                   help="t,u,y column names or 1-based numbers (t may be '-')")
    d.add_argument("--no-delay", action="store_true", help="fit without a dead time")
    d.add_argument("--settling-time", type=float, default=None,
                   help="desired closed-loop settling time, s (default: from the fit)")
    d.add_argument("--wo-ratio", type=float, default=5.0, help="wo / wc (default 5)")
    d.add_argument("--out", default=None, help="also write identify.json, controller.toml, fit.png")
    d.add_argument("--no-figures", action="store_true", help="skip fit.png")
    d.add_argument("--min-fit", type=float, default=0.8,
                   help="fit fraction below which a fit whose residual is more than noise is "
                   "poor (default 0.8)")
    d.add_argument("--accept", action="store_true",
                   help="use a poor fit anyway (exit 0, outputs written)")
    d.add_argument("--accept-poor-fit", action="store_true", help=argparse.SUPPRESS)
    d.set_defaults(func=identify.run)
    x = sub.add_parser(
        "export", help="write a tuned controller as C, JSON or Python for a target",
        description="Write the exact discrete controller of a result.json (jadrc autotune) or "
        "of a spec's [controller] as C99 (<prefix>_controller.h/.c: no heap, no includes), "
        "JSON (schema jadrc.controller/1) or a dependency-free Python module.  Linear LADRC of "
        "any order and form (limits, rate limit, half-gain, input delay) and PID; nonlinear "
        "options (fal, TD, model information) are refused with the reason.")
    x.add_argument("source", help="result.json of jadrc autotune, or a TOML spec")
    x.add_argument("--format", choices=("c", "json", "python"), default="c",
                   help="output format (default c)")
    x.add_argument("--out", default="export", help="output directory (default ./export)")
    x.add_argument("--precision", choices=("double", "float"), default="double",
                   help="C arithmetic type (jadrc_real; default double)")
    x.add_argument("--prefix", default="jadrc",
                   help="name prefix of the C types, functions and files (default jadrc; "
                   "distinct prefixes put several controllers in one firmware)")
    x.add_argument("--point", default="final",
                   help="which point of a result.json: final (default), initial, a baseline "
                   "or a PID reference (simc_pid, tuned_pid)")
    x.add_argument("--force", action="store_true",
                   help="write a point that fails the checks (unstable closed loop by the "
                   "linear analysis, b0 of the wrong sign, diverged runs, an unmet "
                   "[tune.robustness] constraint); the reasons go into its header")
    x.set_defaults(func=export.run)
    sp = sub.add_parser("show-spec", help="print the embedded default spec")
    sp.set_defaults(func=_show_spec)
    return p


def compilation_cache(*, disabled: bool = False):
    """Turn on the persistent caches for this process (:func:`jadrc.io.enable_cache` in
    :func:`jadrc.io.xla_cache.cache_dir`: a command run again with the same structure loads its
    compiled functions and traced programs instead of making them).  Off with ``--no-cache`` or
    ``JADRC_NO_CACHE=1``; a cache directory that cannot be created is skipped silently (the run
    is only slower).  Every compiled program is kept by default
    (``$JADRC_CACHE_MIN_COMPILE_S``, the least compile time in seconds that JAX keeps, is 0):
    a warm ``jadrc autotune`` still compiled about 50 small programs (1.5-2 s in all) at JAX's
    threshold of 0.5 s, and loads them in milliseconds."""
    if disabled or os.environ.get("JADRC_NO_CACHE", "") not in ("", "0"):
        return None
    raw = os.environ.get("JADRC_CACHE_MIN_COMPILE_S", "")
    try:
        min_s = float(raw) if raw else 0.0
    except ValueError:
        min_s = math.nan
    if not 0.0 <= min_s < math.inf:
        raise ValueError(f"JADRC_CACHE_MIN_COMPILE_S must be a number of seconds, got {raw!r}")
    from ..io.xla_cache import cache_dir, enable_cache

    return enable_cache(cache_dir(), min_compile_s=min_s)


def _version():
    from .. import __version__

    return f"jadrc {__version__}"


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    # SIGINT raises KeyboardInterrupt and is remembered: one that Python drops (delivered inside a
    # garbage-collector callback) still stops the command at its next progress update
    with sigint_remembered():
        rc = _run(args, argv)
        if rc == 0 and requested():  # dropped while the last step ran: the outputs are complete
            print("jadrc: interrupted (after the outputs were complete)", file=sys.stderr)
            return 130
        return rc


def _run(args, argv) -> int:
    # the command line only: main([...]) called from Python leaves JAX's configuration alone
    try:
        compilation_cache(disabled=args.no_cache or argv is not None)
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
    except Exception as e:  # an interrupt that a library wrapped (e.g. inside a compilation)
        if _interrupted(e) or requested():
            print("jadrc: interrupted", file=sys.stderr)
            return 130
        raise


def _interrupted(e: BaseException) -> bool:
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

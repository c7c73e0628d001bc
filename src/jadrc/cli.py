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

        for name, fn in (("response.png", plotting.plot_response),
                         ("estimation_errors.png", plotting.plot_estimation_errors)):
            fig = fn({"LADRC": res}, title=spec.raw.get("description", spec.source))
            _io.atomic_savefig(fig, out / name, dpi=110)
            plotting.close(fig)
    print(f"jadrc simulate: {spec.source}: {len(arrays['t'])} samples in {wall:.2f} s; "
          f"ISE {m['ise']}, IAE {m['iae']}, peak |u| {m['peak_u']}; wrote {out}/")
    if m["diverged"]:
        print(f"jadrc: simulation DIVERGED at t = {m['t_diverged']:.4g} s (state frozen from "
              f"there; metrics cover the run up to then)", file=sys.stderr)
        return EXIT_DIVERGED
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

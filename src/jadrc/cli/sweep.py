"""``jadrc sweep``."""

from __future__ import annotations

import dataclasses
import sys

from ._common import OutDir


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


def _chunk_progress(args):
    """``progress(done, total, elapsed)`` for :func:`jadrc.sweep.run_sweep`: a bar over chunks."""
    from ..io.progress import Progress

    bar = Progress("  chunks", "always" if args.progress else (not args.quiet), every=1,
                   width=30)
    if not bar.tty:  # the old bar: only on a terminal unless --progress
        bar.enabled = False
    said = []

    def progress(done, total, elapsed):
        bar.update(done, total, eta=True)
        # without a bar, a long sweep still says once how long it will take
        if not bar.enabled and not args.quiet and not said and done < total:
            left = elapsed / done * (total - done)
            if left > 30:
                said.append(1)
                print(f"jadrc sweep: {done} of {total} chunks in {elapsed:.1f} s; about "
                      f"{_duration(left)} to go", file=sys.stderr)

    return progress


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def run(args) -> int:
    _setup_devices(args)
    import jax

    from .. import sweep as sw
    from ..config.spec import load_spec
    from ..sweep.outputs import write_sweep

    spec = load_spec(args.spec, tables=("sweep",))  # a [tune] table is ignored here
    if spec.sweep is None:
        raise ValueError(f"spec: {spec.source} has no [sweep] table (see jadrc sweep --help)")
    cfg = spec.sweep
    if args.chunk is not None:
        if args.chunk < 1:
            raise ValueError(f"--chunk must be >= 1, got {args.chunk}")
        cfg = dataclasses.replace(cfg, chunk=args.chunk)
    main_proc = jax.process_index() == 0
    out = OutDir(args.out, "sweep") if main_proc else None
    est = sw.estimate(spec, cfg)
    if main_proc and not args.quiet:
        from .._resources import human_bytes

        print(f"jadrc sweep: {spec.source}: {cfg.size:,} variations over "
              f"{', '.join(cfg.names)} on {jax.device_count()} {jax.default_backend()} "
              f"device(s): {est['plant_steps']:.3g} plant-steps, results about "
              f"{human_bytes(est['result_bytes'])}", file=sys.stderr)
    res = sw.run_sweep(spec, cfg, devices=args.devices,
                       progress=_chunk_progress(args) if main_proc else None)
    if main_proc:
        summary = write_sweep(out.path, spec, res, csv=not args.no_csv,
                              figures=not args.no_figures)
        out.finish()
        th = summary["throughput"]
        print(f"jadrc sweep: {res.size} variations, {summary['success_rate']:.1%} stable "
              f"({summary['diverged']} diverged, {summary['unstable_not_diverged']} failed "
              f"without diverging), {summary['settled_rate']:.1%} settled by "
              f"{cfg.settle_by:g} T; "
              f"{th['wall_s']:.2f} s + {th['compile_s']:.1f} s compile on {res.devices} "
              f"device(s): {th['plant_steps_per_s']:.3g} plant-steps/s; wrote {args.out}/")
    return 0

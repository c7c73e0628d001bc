"""``jadrc sweep``."""

from __future__ import annotations

import dataclasses
import sys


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

    def progress(done, total, elapsed):
        bar.update(done, total, eta=True)

    return progress


def run(args) -> int:
    _setup_devices(args)
    import jax

    from .. import sweep as sw
    from ..config.spec import load_spec
    from ..sweep.outputs import write_sweep

    spec = load_spec(args.spec)
    if spec.sweep is None:
        raise ValueError(f"spec: {spec.source} has no [sweep] table (see jadrc sweep --help)")
    cfg = spec.sweep
    if args.chunk is not None:
        if args.chunk < 1:
            raise ValueError(f"--chunk must be >= 1, got {args.chunk}")
        cfg = dataclasses.replace(cfg, chunk=args.chunk)
    main_proc = jax.process_index() == 0
    if main_proc and not args.quiet:
        print(f"jadrc sweep: {spec.source}: {cfg.size} variations over "
              f"{', '.join(cfg.names)} on {jax.device_count()} {jax.default_backend()} "
              f"device(s)", file=sys.stderr)
    res = sw.run_sweep(spec, cfg, devices=args.devices,
                       progress=_chunk_progress(args) if main_proc else None)
    if main_proc:
        summary = write_sweep(args.out, spec, res, csv=not args.no_csv,
                              figures=not args.no_figures)
        th = summary["throughput"]
        print(f"jadrc sweep: {res.size} variations, {summary['success_rate']:.1%} stable "
              f"({summary['diverged']} diverged, {summary['unstable_not_diverged']} failed "
              f"without diverging), {summary['settled_rate']:.1%} settled by "
              f"{cfg.settle_by:g} T; "
              f"{th['wall_s']:.2f} s + {th['compile_s']:.1f} s compile on {res.devices} "
              f"device(s): {th['plant_steps_per_s']:.3g} plant-steps/s; wrote {args.out}/")
    return 0

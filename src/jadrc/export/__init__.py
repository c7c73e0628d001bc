"""Export a tuned controller for a target: C99 (``<prefix>_controller.h/.c``), JSON (the
``jadrc.controller/1`` description, :mod:`jadrc.export.model`) or a dependency-free Python
module, each the exact discrete controller that jadrc simulated (tests replay 10^4 closed-loop
samples against jadrc's own step).

>>> from jadrc.export import describe, write_export
>>> write_export(describe(ctrl), "c", "firmware/")          # doctest: +SKIP
"""

from __future__ import annotations

import json
from pathlib import Path

from .c import PRECISIONS, c_sources, check_prefix
from .model import SCHEMA, ExportError, describe
from .python import python_source

__all__ = ["SCHEMA", "FORMATS", "PRECISIONS", "ExportError", "describe", "c_sources",
           "python_source", "export_sources", "write_export", "load_controller",
           "load_checked", "operating_point", "absolute_limits"]

FORMATS = ("c", "json", "python")


def export_sources(d: dict, fmt: str, *, precision: str = "double",
                   prefix: str = "jadrc") -> dict:
    """``{filename: text}`` of the export of the description ``d`` in the format ``fmt``."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    prefix = check_prefix(prefix)
    multi = d["type"] in ("ddc", "scheduled")
    if fmt == "c":
        if multi:
            from .multi import c_sources_multi

            return c_sources_multi(d, precision, prefix)
        return c_sources(d, precision=precision, prefix=prefix)
    if precision != "double":
        raise ValueError(f"--precision {precision} applies to the C export only (JSON and "
                         "Python carry float64 numbers)")
    if fmt == "json":
        from ..io.files import json_text

        return {f"{prefix}_controller.json": json_text(d)}
    if multi:
        from .multi import python_multi

        return {f"{prefix}_controller.py": python_multi(d)}
    return {f"{prefix}_controller.py": python_source(d)}


def write_export(d: dict, fmt: str, out, *, precision: str = "double",
                 prefix: str = "jadrc") -> list[Path]:
    """Write the export of ``d`` into the directory ``out`` (atomically, file by file);
    returns the paths written."""
    from ..io import files

    srcs = export_sources(d, fmt, precision=precision, prefix=prefix)
    out = Path(out)
    return [files.atomic_write_text(out / name, text) for name, text in srcs.items()]


def load_controller(path, point: str = "final"):
    """``(controller, tuning, source)`` from a ``result.json`` of ``jadrc autotune`` (its
    ``point``: ``final``, ``initial``, a baseline or a PID reference) or a spec TOML (its
    ``[controller]``; ``point`` must then be ``final``).  The controller's leaves are float64
    (the tuned values as written, whatever the JAX default)."""
    import jax

    with jax.enable_x64(True):
        return _load(path, point)[:3]


def load_checked(path, point: str = "final"):
    """``(controller, tuning, source, checks)``: :func:`load_controller` and what
    :func:`jadrc.export.safety.assess` finds: ``checks = {"loop": one line on the closed loop
    with the nominal plant, "unsafe": [one sentence per reason the point is unsafe]}``."""
    import jax

    from .safety import assess, loop_line

    with jax.enable_x64(True):
        ctrl, tuning, source, spec, entry = _load(path, point)
    loop, problems = assess(spec, ctrl, entry)
    checks = {"loop": loop_line(loop), "unsafe": problems}
    op = operating_point(spec)
    if op is not None:
        with jax.enable_x64(True):
            ctrl = absolute_limits(ctrl, op["u_op"])
        checks["operating_point"] = (
            f"Operating point: u_op = {op['u_op']:.6g}, y_op = {op['y_op']:.6g} (the tuning ran "
            "in deviation variables; y, r and u here are absolute, the limits u_op + the "
            "spec's u_min / u_max). Start with *_init_bumpless(s, y, u, r) at the running "
            "actuator value u.")
    return ctrl, tuning, source, checks


def operating_point(spec):
    """``{u_op, y_op}`` of the spec's ``[plant]`` (a model in deviation variables), or None
    where both are 0."""
    plant = (spec.raw or {}).get("plant") or {}
    op = {"u_op": float(plant.get("u_op", 0.0)), "y_op": float(plant.get("y_op", 0.0))}
    return op if op["u_op"] or op["y_op"] else None


def absolute_limits(ctrl, u_op: float):
    """``ctrl`` with its magnitude limits moved from deviation to absolute terms
    (``u_op + u_min``, ``u_op + u_max``).  A linear LADRC or PID is otherwise the same in
    both: its observer (integrator) takes up the offset ``u_op``."""
    import equinox as eqx
    import jax.numpy as jnp

    if not u_op:
        return ctrl
    return eqx.tree_at(lambda c: (c.u_min, c.u_max), ctrl,
                       (jnp.asarray(ctrl.u_min) + u_op, jnp.asarray(ctrl.u_max) + u_op))


def _load(path, point):
    from ..config.spec import load_spec

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no such file: {p} (give a result.json of jadrc autotune or a TOML "
                         "spec)")
    if p.suffix.lower() == ".toml":
        if point != "final":
            raise ValueError(f"--point {point!r}: a spec has one controller; --point applies to "
                             "a result.json")
        spec = load_spec(p, tables=())
        return spec.controller, {}, f"[controller] of {p}", spec, None
    try:
        res = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{p}: not a JSON result file ({e}); give a result.json of jadrc "
                         "autotune or a .toml spec") from None
    if not isinstance(res, dict) or "final" not in res:
        raise ValueError(f"{p}: not a result.json of jadrc autotune (no 'final' point)")
    if "estimator" in res or "gyro" in res:
        raise ExportError(f"{p}: a MEMS gyroscope estimator tuning is not a loop controller; "
                          "export supports LADRC and PID loops")
    spec_info = res.get("spec")
    if not isinstance(spec_info, dict) or not spec_info.get("toml"):
        raise ValueError(f"{p}: holds no embedded spec (written before jadrc embedded it, or "
                         "from a spec built in Python); export from the spec instead: jadrc "
                         "export SPEC.toml, with the tuned values written into [controller]")
    import tomllib

    from ..config.spec import parse_spec

    spec = parse_spec(tomllib.loads(spec_info["toml"]), spec_info.get("source", "<spec>"),
                      tables=())
    points = {"final": res["final"], "initial": res.get("initial")}
    points.update(res.get("baselines") or {})
    refs = res.get("pid_references") or {}
    allowed = [k for k, v in points.items() if isinstance(v, dict)] + list(refs)
    if point in refs:
        from ..tune.pid_reference import reference_pid

        e = refs[point]
        ctrl = reference_pid(spec, e["params"])
    elif point in allowed:
        from .._params import set_params

        e = points[point]
        names = list(res.get("parameters") or e["params"])
        ctrl = set_params(spec.controller, names, [float(e["params"][n]) for n in names])
    else:
        raise ValueError(f"--point {point!r}: not in {p}; allowed: {', '.join(allowed)}")
    tuning = {"point": point, **{k: v for k, v in e["params"].items()}}
    if e.get("cost") is not None:
        tuning["objective"] = e["cost"]
    # the loop's Ms and margins are recomputed at export (jadrc.export.safety), not copied
    return ctrl, tuning, f"{p} (point {point!r} of jadrc autotune on {spec.source})", spec, e

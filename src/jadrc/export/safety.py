"""What ``jadrc export`` checks before it writes a controller for a target.

:func:`assess` recomputes the closed loop of the controller with the spec's nominal plant
(the exact float64 linear analysis, linearized at the scenario's final reference for a
nonlinear plant: :func:`jadrc.analysis.robustness.robustness_report`) and reads what the tuning
recorded of the exported point.  A point is unsafe when:

* the linear analysis calls the closed loop unstable;
* ``b0`` has the opposite sign of the plant's input gain;
* runs of the point diverged in the tuning's simulations;
* a ``[tune.robustness]`` constraint was not met at the point;
* its objective is not finite.

``jadrc export`` refuses an unsafe point unless ``--force``; the reasons then go into the
written header.
"""

from __future__ import annotations

import math

__all__ = ["assess", "loop_line"]


def assess(spec, ctrl, entry: dict | None = None) -> tuple[dict, list[str]]:
    """``(loop, problems)``: the loop's analysis (``{available, stable, ms, gain_margin,
    phase_margin, ...}`` of :func:`~jadrc.analysis.robustness.robustness_report`) and one sentence
    per reason the point is unsafe (see the module; empty: none found).  ``entry``: the point
    as ``result.json`` records it (``diverged_runs``, ``constraints``, ``cost``), or None for a
    spec's own ``[controller]``."""
    import jax

    from ..analysis.robustness import b0_sign_problem, robustness_report
    from ..tune.result import operating_point

    problems = []
    # every scenario's operating point: a schedule (and a nonlinear plant's linearization)
    # differs between them
    with jax.enable_x64(True):
        r_ops = list(dict.fromkeys([operating_point(spec)] + [
            operating_point(spec, sc.sim_kwargs) for sc in spec.scenarios]))
        loops = [robustness_report(ctrl, spec.plant, r_op) for r_op in r_ops]
        sign = b0_sign_problem(ctrl, spec.plant, r_ops[0])
    if sign:
        problems.append(sign)
    for lp, r_op in zip(loops, r_ops):
        if lp.get("available") and not lp["stable"]:
            problems.append(f"the closed loop with the spec's nominal plant is UNSTABLE by the "
                            f"linear analysis{_where(lp, r_op, len(r_ops) > 1)}")
    ok = [(lp["ms"], i) for i, lp in enumerate(loops) if lp.get("available") and lp["stable"]]
    bad = [i for i, lp in enumerate(loops) if lp.get("available") and not lp["stable"]]
    loop = loops[bad[0] if bad else max(ok)[1] if ok else 0]  # the worst point
    if len(r_ops) > 1 and loop.get("available"):
        loop = {**loop, "points": len(r_ops)}
    e = entry or {}
    div = e.get("diverged_runs")
    if div:
        problems.append(f"{div} run(s) of this point diverged in the tuning's simulations")
    unmet = [f"{k} {'<=' if c.get('sense') == 'max' else '>='} {c.get('bound')} (reached "
             f"{'none' if c.get('value') is None else format(c['value'], '.4g')})"
             for k, c in (e.get("constraints") or {}).items() if not c.get("met", True)]
    if unmet:
        problems.append("[tune.robustness] not met: " + "; ".join(unmet))
    cost = e.get("cost")
    if cost is not None and not math.isfinite(cost):
        problems.append(f"its objective is {cost}")
    return loop, problems


def _where(loop, r_op, always=False):
    if not (loop.get("linearized") or always):
        return ""
    return f" ({'linearized ' if loop.get('linearized') else ''}at r = {_fmt_r(r_op)})"


def loop_line(loop: dict) -> str:
    """The closed loop in one line for the generated header."""
    if not loop.get("available"):
        return f"Closed loop: no linear analysis ({loop.get('reason', 'not available')})."
    at = ""
    if loop.get("points"):
        r = (loop.get("frozen_at") or (loop.get("operating_point") or {}).get("r"))
        at = f" (the worst of {loop['points']} operating points{_at(r)})"
    if not loop["stable"]:
        return f"Closed loop with the nominal plant: UNSTABLE (linear analysis){at}."
    parts = [f"Ms = {loop['ms']:.4g}"]
    gm, pm = loop.get("gain_margin"), loop.get("phase_margin")
    parts.append("gain margin " + ("none (never crosses -180 deg)" if gm is None else
                                   f"{gm:.4g} ({20 * math.log10(gm):.3g} dB)" if gm > 0 else
                                   f"{gm:.4g}"))
    parts.append("phase margin " + ("none" if pm is None else f"{pm:.4g} deg"))
    return "Closed loop with the nominal plant: stable, " + ", ".join(parts) + at + "."


def _at(r) -> str:
    return "" if r is None else f": r = {_fmt_r(r)}"


def _fmt_r(r) -> str:
    """An operating point: one number, or ``[a, b, ...]`` for one per loop."""
    v = list(r) if isinstance(r, (list, tuple)) else [r]
    return f"{v[0]:g}" if len(v) == 1 else "[" + ", ".join(f"{x:g}" for x in v) + "]"

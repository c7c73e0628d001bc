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
    with jax.enable_x64(True):
        r_op = operating_point(spec)
        loop = robustness_report(ctrl, spec.plant, r_op)
        sign = b0_sign_problem(ctrl, spec.plant, r_op)
    if sign:
        problems.append(sign)
    if loop.get("available") and not loop["stable"]:
        problems.append(f"the closed loop with the spec's nominal plant is UNSTABLE by the "
                        f"linear analysis{_where(loop, r_op)}")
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


def _where(loop, r_op):
    if not loop.get("linearized"):
        return ""
    r = f"{r_op:g}" if isinstance(r_op, float) else "[" + ", ".join(f"{v:g}" for v in r_op) + "]"
    return f" (linearized at r = {r})"


def loop_line(loop: dict) -> str:
    """The closed loop in one line for the generated header."""
    if not loop.get("available"):
        return f"Closed loop: no linear analysis ({loop.get('reason', 'not available')})."
    if not loop["stable"]:
        return "Closed loop with the nominal plant: UNSTABLE (linear analysis)."
    parts = [f"Ms = {loop['ms']:.4g}"]
    gm, pm = loop.get("gain_margin"), loop.get("phase_margin")
    parts.append("gain margin " + ("none (never crosses -180 deg)" if gm is None else
                                   f"{gm:.4g} ({20 * math.log10(gm):.3g} dB)" if gm > 0 else
                                   f"{gm:.4g}"))
    parts.append("phase margin " + ("none" if pm is None else f"{pm:.4g} deg"))
    return "Closed loop with the nominal plant: stable, " + ", ".join(parts) + "."

"""PID references for autotune: Skogestad's SIMC rules from the process model, and a PID tuned
by the same objective and constraints as the ADRC.

SIMC (S. Skogestad, "Simple analytic rules for model reduction and PID controller tuning",
J. Process Control 13, 2003), with ``tau_c = theta`` (the "tight control, good robustness"
choice):

* the plant's model ``K (1 + tz s) / prod(1 + tau_i s) [/ s] e^(-theta_0 s)`` is reduced by the
  **half rule** (lags sorted, largest first; a right-half-plane zero ``tz < 0`` adds ``-tz`` to the
  dead time; the sampled loop adds ``dt / 2``):
  FOPDT ``tau_1 = t_1 + t_2 / 2``, ``theta = theta_0 + t_2 / 2 + sum_(i>=3) t_i + ...``;
  SOPDT ``tau_1 = t_1``, ``tau_2 = t_2 + t_3 / 2``, ``theta = theta_0 + t_3 / 2 + sum_(i>=4) t_i
  + ...``;
* PI (FOPDT): ``K_c = tau_1 / (K (tau_c + theta))``, ``T_i = min(tau_1, 4 (tau_c + theta))``;
* PID (SOPDT with ``tau_2 > theta``), series form: the same ``K_c``, ``T_i`` and ``T_d = tau_2``;
* integrating (``K e^(-theta s) / s``, the largest lag as ``tau_2`` of a PID when it exceeds
  ``theta``): ``K_c = 1 / (K (tau_c + theta))``, ``T_i = 4 (tau_c + theta)``.

Both references are evaluated on the tuner's own objective (same scenario, plant batch, noise
keys and cost), with the ADRC's limits and sample time, a derivative filter ``N = 10`` and
back-calculation anti-windup.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["simc", "pid_references"]


def simc(plant, dt: float, tau_c: float | None = None) -> dict:
    """SIMC settings for a :class:`~jadrc.plants.ProcessPlant` sampled at ``dt`` (see module):
    ``{model, K, tau1, tau2, theta, tau_c, kc, ti, td, form, kp, ki, kd, formulas}``.
    Raises ValueError for a left-half-plane zero (``tz > 0``: not covered by the half rule)."""
    from ..plants import ProcessPlant

    if not isinstance(plant, ProcessPlant):
        raise ValueError(f"SIMC needs a process model (plant type 'process'), got "
                         f"{type(plant).__name__}")
    K = float(np.asarray(plant.K))
    t = sorted((float(v) for v in np.asarray(plant.tau, dtype=float)), reverse=True)
    tz = 0.0 if plant.tz is None else float(np.asarray(plant.tz))
    if tz > 0:
        raise ValueError(f"SIMC: a left-half-plane zero (tz = {tz:g} > 0) is not covered by the "
                         "half rule")
    extra = float(np.asarray(plant.dead_time)) - tz + dt / 2  # -tz: an RHP zero as dead time
    t = t + [0.0, 0.0, 0.0]
    if plant.integrating:
        tau2 = t[0] + t[1] / 2
        theta2 = extra + t[1] / 2 + sum(t[2:])
        pid = tau2 > theta2
        theta = theta2 if pid else extra + sum(t)
        tau_c = theta if tau_c is None else tau_c
        kc = 1.0 / (abs(K) * (tau_c + theta))
        ti = 4.0 * (tau_c + theta)
        td = tau2 if pid else 0.0
        model = "integrating with lag" if pid else "integrating"
        tau1 = math.inf
        formulas = ("K_c = 1 / (K (tau_c + theta)), T_i = 4 (tau_c + theta)"
                    + (", T_d = tau_2" if pid else ""))
    else:
        theta_s = extra + t[2] / 2 + sum(t[3:])
        tau2 = t[1] + t[2] / 2
        pid = tau2 > theta_s
        if pid:
            tau1, theta, model = t[0], theta_s, "SOPDT"
        else:
            tau1, theta, tau2, model = t[0] + t[1] / 2, extra + t[1] / 2 + sum(t[2:]), 0.0, \
                "FOPDT"
        tau_c = theta if tau_c is None else tau_c
        kc = tau1 / (abs(K) * (tau_c + theta))
        ti = min(tau1, 4.0 * (tau_c + theta))
        td = tau2 if pid else 0.0
        formulas = ("K_c = tau_1 / (K (tau_c + theta)), T_i = min(tau_1, 4 (tau_c + theta))"
                    + (", T_d = tau_2 (series form)" if pid else ""))
    kp, ki, kd = kc * (1 + td / ti), kc / ti, kc * td
    return {"model": model, "K": K, "tau1": tau1 if math.isfinite(tau1) else None,
            "tau2": tau2 if pid else None, "theta": theta, "tau_c": tau_c, "kc": kc, "ti": ti,
            "td": td, "form": "PID" if pid else "PI", "kp": kp, "ki": ki, "kd": kd,
            "formulas": formulas, "half_rule": "Skogestad 2003, incl. dt/2 for the sampled loop"}


def reference_pid(spec, gains: dict):
    """The reference :class:`~jadrc.control.PID` of ``spec`` with ``gains`` (``kp``, and
    ``ki`` / ``kd``, 0 when absent): the spec controller's sample time and limits, the sign of
    the process gain."""
    from ..control import PID

    c = spec.controller
    umin, umax = (float(np.ravel(np.asarray(v))[0]) for v in c.limits())
    sign = 1.0 if float(np.asarray(spec.plant.K)) > 0 else -1.0
    return PID(kp=gains["kp"], ki=gains.get("ki", 0.0), kd=gains.get("kd", 0.0), dt=c.dt,
               u_min=umin, u_max=umax, sign=sign)


def _pid_problem(problem, gains: dict):
    """A :class:`~jadrc.tune.Problem` of the same objective with a PID in the loop."""
    from .config import BaselineConfig
    from .objective import Problem

    spec, cfg = problem.spec, problem.cfg
    pid = reference_pid(spec, gains)
    names = [n for n in ("kp", "ki", "kd") if gains[n] > 0]
    spec2 = dataclasses.replace(spec, controller=pid)
    cfg2 = dataclasses.replace(
        cfg, params=names, init={n: gains[n] for n in names},
        bounds={n: (gains[n] / 30.0, gains[n] * 30.0) for n in names}, constraints=[],
        multi_start=1, baselines=BaselineConfig(hand=None, rule_k=[], random_search=False,
                                                nelder_mead=False, cmaes=False))
    p2 = Problem(spec2, cfg2)
    # the same objective: the ADRC start's divisors of the scenarios' tracking terms
    p2.set_tracking_scale(problem.tracking_scale(), problem.tracking_scale_note)
    return p2


def pid_references(problem, *, tuned: bool = True):
    """``(entries, skipped, pid_problem)``: ``simc_pid`` and (``tuned``) ``tuned_pid`` on the
    problem's objective, each ``{params, cost, tracking, noise, diverged_runs, simulations,
    robustness, constraints?, simc?}``; ``skipped`` says why a reference could not be made;
    ``pid_problem`` is the PID's :class:`~jadrc.tune.Problem` (None when skipped)."""
    from .optimize import Tracker
    from .result import add_robustness, entry
    from .solvers import Start, solver_for

    spec, cfg = problem.spec, problem.cfg
    if getattr(spec.controller, "dt", None) is None:
        return {}, {"pid": "the PID reference is discrete: the controller is continuous"}, None
    if spec.plant.n_outputs != 1:
        return {}, {"pid": "the PID reference is SISO"}, None
    if cfg.cost.h2_weight:
        return {}, {"pid": "tune.cost.h2_weight is the LADRC's analytic noise measure"}, None
    try:
        rule = simc(spec.plant, spec.controller.dt)
    except ValueError as e:
        return {}, {"simc_pid": str(e)}, None
    p2 = _pid_problem(problem, rule)
    z0 = p2.z_of(p2.cfg.init)
    J, s = p2.value(z0)
    out = {"simc_pid": dict(entry(p2, z0, J, s, sims=p2.sims_per_eval), controller="pid",
                            simc=rule)}
    if tuned:
        from ..io.progress import Progress

        tr = Tracker(p2, Progress("tuned_pid", False), cfg.iterations, False)
        tr.offer(J, z0, s)
        tr.sims += p2.sims_per_eval
        solver_for(cfg).run(p2, tr, Start(z0, J, s))
        Jb, zb, sb = tr.best
        out["tuned_pid"] = dict(entry(p2, zb, Jb, sb, sims=tr.sims), controller="pid",
                                start="simc_pid")
    add_robustness(p2, list(out.values()))
    if p2.robustness is not None:
        for e in out.values():
            e["constraints"] = p2.robustness.report(p2.z_of(e["params"]))
    for e in out.values():  # the full gain set (an untuned kd = 0 included)
        e["params"] = {"kp": e["params"].get("kp", rule["kp"]),
                       "ki": e["params"].get("ki", rule["ki"]),
                       "kd": e["params"].get("kd", rule["kd"])}
    return out, {}, p2

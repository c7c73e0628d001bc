"""``jadrc autotune --from-step``: a tuning spec built from an identified process model.

:func:`spec_from_fit` writes the TOML a control engineer would write by hand from the model of
:func:`jadrc.analysis.process_id.identify_process`:

* ``[plant]``: the ``process`` plant with the identified ``K``, lags and dead time, and the
  record's operating point ``u_op`` / ``y_op`` (the model works in deviations from it);
* ``[controller]``: LADRC of the model's order (or ``order``), ``b0`` from the model (tuned),
  the dead time in the delayed-input ESO (whole samples), and a start that is equivalent to
  Skogestad's SIMC PI for order 1 (``tau_c = theta``: a stable, Ms ~ 1.6 - 1.8 start); with
  the actuator's range (``u_range``, ``--u-range``) the limits ``u_min`` / ``u_max`` as
  deviations from ``u_op``, so that the tuned loop saturates where the real one will
  (``jadrc export`` writes them back in absolute terms);
* ``[[scenario]]``: a unit setpoint step and, apart, a load step at the plant input (``1 / |K|``:
  it would move the open-loop output by one setpoint step), both scaled down to 80 % of the
  actuator's room where a unit step would saturate it (:func:`step_sizes`), measurement noise
  at the level estimated from the record;
* ``[tune]``: ``wc``, ``wo``, ``b0`` and the setpoint path's ``r_tau`` by the default tuner on
  the IAE of both steps plus the noise term,
  ``[tune.robustness] ms`` enforced on every plant of a robust batch that varies ``K``, the
  lags and the dead time by +-2 standard errors of the fit (at least +-10 %).
"""

from __future__ import annotations

import math

__all__ = ["spec_from_fit", "simc_equivalent_start"]


def simc_equivalent_start(model, wo_ratio: float = 5.0) -> dict:
    """``{wc, wo, b0}`` of the order-1 LADRC whose PI equivalent (continuous, ``wo = ratio
    wc``: ``Kp = wo (2 wc + wo) / (b0 (2 wo + wc))``, ``Ki = wc wo^2 / (b0 (2 wo + wc))``) is
    Skogestad's SIMC PI of the FOPDT approximation (half rule) of ``model``."""
    taus = list(model.tau)
    theta = model.dead_time
    if model.integrating:
        tau1 = math.inf
        theta += sum(taus)
    else:
        tau1 = taus[0] + (0.5 * taus[1] if len(taus) > 1 else 0.0)
        theta += 0.5 * taus[1] if len(taus) > 1 else 0.0
        theta += sum(taus[2:])
    theta = max(theta, 1e-9)
    tc = theta
    K = abs(model.K)
    if math.isinf(tau1):  # integrating: Kc = 1 / (K' (tc + theta)), tau_I = 4 (tc + theta)
        kc = 1.0 / (K * (tc + theta))
    else:
        kc = tau1 / (K * (tc + theta))
    ti = min(tau1, 4.0 * (tc + theta))
    r = wo_ratio
    wc = (2.0 + r) / (r * ti)
    wo = r * wc
    b0 = wo * (2.0 * wc + wo) / (kc * (2.0 * wo + wc))
    return {"wc": wc, "wo": wo, "b0": math.copysign(b0, model.K)}


def feasible_start(model, start: dict, order: int, dt: float, delay: float, ms: float):
    """``(start, Ms)``: ``start`` with ``wc`` and ``wo`` lowered together (by 0.75 per try, at
    most 12 tries) until the nominal loop is stable with ``Ms <= ms`` (the tuner then starts
    feasible; the robust batch may still need it lower).  The Ms is of the linear sampled loop
    with the model (:func:`jadrc.analysis.robustness.robustness`)."""
    import jax

    from ..analysis.robustness import robustness_report
    from ..control import LADRC
    from ..plants import ProcessPlant

    with jax.enable_x64(True):
        plant = ProcessPlant(K=model.K, tau=list(model.tau), dead_time=model.dead_time,
                             integrating=model.integrating, dt=dt)
        s = dict(start)
        info = None
        for _ in range(12):
            ctrl = LADRC(order, s["b0"], s["wc"], s["wo"], dt=dt, input_delay=delay)
            info = robustness_report(ctrl, plant)
            if info.get("available") and info["stable"] and info["ms"] <= ms:
                return s, info["ms"]
            s = {"wc": 0.75 * s["wc"], "wo": 0.75 * s["wo"], "b0": s["b0"]}
    return dict(start), (info or {}).get("ms")


def _fmt(v: float) -> str:
    return f"{v:.6g}"


def step_sizes(m, u_range):
    """``(r_step, load, note)``: the setpoint step (output units) and the load step (at the
    plant input, input units) of the generated scenarios.  Without ``u_range``: +1 and
    ``1 / |K|``.  With the actuator's range ``(lo, hi)`` (absolute, around ``m.u0``): each
    steady state asks the actuator to move toward the side with more room, by at most 80 % of
    that room (a step the actuator cannot hold would only measure the limit)."""
    amp = 1.0 / abs(m.K)
    if u_range is None or m.integrating:
        return 1.0, amp, ""
    lo, hi = u_range
    up, down = hi - m.u0, m.u0 - lo
    room = max(up, down)
    side = 1.0 if up >= down else -1.0  # the direction the actuator moves
    du = min(amp, 0.8 * room)
    note = "" if du == amp else (f" (scaled to 80 % of the actuator's room {room:.4g}: a unit "
                                 "step would saturate it)")
    # a setpoint step of r asks for du = r / K; a load step d at the input for du = -d
    return side * math.copysign(du * abs(m.K), m.K), -side * du, note


def spec_from_fit(fit, data: str = "", *, ms: float = 1.7, order: int | None = None,
                  dt: float | None = None, samples: int = 4, iterations: int = 30,
                  u_range=None) -> str:
    """The TOML text of the tuning spec for the chosen model of ``fit`` (see the module).
    ``dt``: the controller's sample time (default the record's).  ``u_range``: the actuator's
    ``(lo, hi)`` in the record's units: the generated ``[controller] u_min / u_max`` are its
    deviations from the record's operating input, ``[plant] u_op`` the operating input (so
    ``jadrc export`` writes the absolute limits)."""
    from ..analysis.process_id import suggest_tuning

    if not ms > 1:
        raise ValueError(f"--ms must be > 1 (a sensitivity peak; 1.2 - 2.0 is the usual range), "
                         f"got {ms}")
    m = fit.best
    if u_range is not None:
        lo, hi = (float(v) for v in u_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"--u-range: give LO,HI with LO < HI (the actuator's range in the "
                             f"record's input units), got {lo:g},{hi:g}")
        if not lo <= m.u0 <= hi:
            raise ValueError(f"--u-range {lo:g},{hi:g}: the record's operating input "
                             f"{m.u0:g} lies outside it; give the actuator's full range")
        u_range = (lo, hi)
    dt = fit.dt if dt is None else float(dt)
    if not dt > 0:
        raise ValueError(f"the sample time must be > 0, got {dt}")
    n = m.adrc_order() if order is None else int(order)
    if n not in (1, 2):
        raise ValueError(f"--order must be auto, 1 or 2 for a process model, got {order}")
    if n == 1:
        start = simc_equivalent_start(m)
        why = "the order-1 LADRC equivalent to Skogestad's SIMC PI (tau_c = theta)"
    else:
        vals, _ = suggest_tuning(m, 2, dt=dt)
        start = {"wc": vals["wc"], "wo": vals["wo"], "b0": vals["b0"]}
        why = "wc from a settling time of 2 sum(T) + 4 L, wo = 5 wc, b0 from the model"
    # keep the start inside what the sample time resolves
    cap = 0.3 / dt
    if start["wo"] > cap:
        f = cap / start["wo"]
        start = {"wc": start["wc"] * f, "wo": cap, "b0": start["b0"]}
    delay = round(m.dead_time / dt) * dt
    start, start_ms = feasible_start(m, start, n, dt, delay, ms)
    why += f"; nominal Ms {start_ms:.3g}" if start_ms is not None else ""
    scale = sum(m.tau) + m.dead_time
    t_load = max(5.0 * scale * (2.0 if m.integrating else 1.0), 50 * dt)
    t_final = 2.0 * t_load
    steps = t_final / dt
    if steps > 20000:
        raise ValueError(f"the scenario would take {steps:.0f} samples (the process scale "
                         f"{scale:.4g} s at dt = {dt:g} s); give a larger controller sample time "
                         f"(--sample-time)")
    sd = dict(m.std)
    vals = {"K": m.K, "dead_time": m.dead_time,
            **{f"tau.{i + 1}": v for i, v in enumerate(m.tau)}}
    vary = {}
    for k, v in vals.items():
        s = sd.get(k, math.nan)
        half = max(2.0 * s if math.isfinite(s) else 0.0, 0.1 * abs(v))
        half = min(half, 0.5 * abs(v))  # a model this uncertain: vary by +-50 % at most
        if k == "dead_time" and v <= 0:
            continue
        lo, hi = v - half, v + half
        if k != "K":
            lo = max(lo, 1e-3 * max(abs(v), dt)) if k != "dead_time" else max(lo, 0.0)
        vary[k] = (lo, hi)
    params = ["wc", "wo", "b0"] if m.K > 0 else ["wc", "wo"]
    lag = ", ".join(_fmt(v) for v in m.tau)
    lines = [
        f"# Generated by jadrc autotune --from-step {data}",
        f"# Identified: {m.kind}  {m.describe()}  (fit {m.fit_fraction:.1%}, chosen by BIC; "
        f"standard errors " + ", ".join(f"{k} {v:.3g}" for k, v in sd.items()) + ")",
        "# Edit and re-run: jadrc autotune spec.toml",
        f'description = "from a step test ({m.kind}), setpoint and load steps, Ms <= {ms:g}"',
        "", "[plant]", 'type = "process"', f"K = {_fmt(m.K)}", f"tau = [{lag}]",
        f"dead_time = {_fmt(m.dead_time)}"]
    if m.integrating:
        lines.append("integrating = true")
    lines += [f"u_op = {_fmt(m.u0)}   # the record's operating input: the model, u_min and "
              "u_max are deviations from it", f"y_op = {_fmt(m.offset)}   # the record's "
              "operating output"]
    if "dead_time" in vary:
        lines.append(f"max_dead_time = {_fmt(vary['dead_time'][1] + dt)}   "
                     "# the delay line covers the robust batch")
    r_tau = 1.0 / start["wc"]  # the reference model as fast as the start's loop
    lines += ["", "[controller]", f"order = {n}",
              f"b0 = {_fmt(start['b0'])}", f"wc = {_fmt(start['wc'])}",
              f"wo = {_fmt(start['wo'])}   # start: {why}", f"dt = {_fmt(dt)}",
              f"r_tau = {_fmt(r_tau)}   # 2-DOF setpoint path: the reference model's time "
              "constant, s (tuned; it leaves the loop's Ms alone)"]
    if delay > 0:
        lines.append(f"input_delay = {_fmt(delay)}   # the fitted dead time in whole samples "
                     "(delayed-input ESO)")
    if u_range is not None:
        lines += [f"u_min = {_fmt(u_range[0] - m.u0)}   # the actuator's {_fmt(u_range[0])} "
                  "in deviation from u_op (jadrc export writes the absolute value)",
                  f"u_max = {_fmt(u_range[1] - m.u0)}   # the actuator's {_fmt(u_range[1])}"]
    r_step, load, step_note = step_sizes(m, u_range)
    noise = []
    if m.noise_std > 0 and math.isfinite(m.noise_std):
        noise = ["noise = { std = " + _fmt(m.noise_std) + " }   # the record's measurement "
                 "noise"]
    lines += ["", f"[[scenario]]   # a setpoint step{step_note}", 'name = "setpoint"',
              f"t_final = {_fmt(t_load)}",
              f'reference = {{ type = "step", t0 = 0.0, amplitude = {_fmt(r_step)} }}', *noise,
              "", "[[scenario]]   # a load step at the plant input (it would move the open-loop "
              f"output by one setpoint step){step_note}", 'name = "load"',
              f"t_final = {_fmt(t_load)}",
              "disturbance = { type = \"step\", t0 = 0.0, amplitude = " + _fmt(load) + " }",
              *noise]
    lo_hi = {"wc": (start["wc"] / 30, min(start["wc"] * 30, 0.5 / dt)),
             "wo": (start["wo"] / 30, 1.0 / dt),
             "b0": (abs(start["b0"]) / 10, abs(start["b0"]) * 10),
             "r_tau": (min(dt, r_tau / 30), r_tau * 30)}
    params = params + ["r_tau"]
    lines += ["", "[tune]   # the default tuner: SLSQP (the Ms bound as a constraint) from "
              "the start, a global stage, a batched polish, SLSQP from the best",
              "params = [" + ", ".join(f'"{p}"' for p in params) + "]",
              f"iterations = {iterations}", "",
              "[tune.bounds]   # decades around the start; wo up to the sampled loop's 1/dt"]
    lines += [f"{p} = [{_fmt(lo_hi[p][0])}, {_fmt(lo_hi[p][1])}]" for p in params]
    lines += ["", "[tune.cost]", 'tracking = "iae"', "noise_keys = 2", "",
              "[tune.robustness]", f"ms = {ms:g}"]
    if vary and samples > 1:
        lines += ["", "[tune.robust]   # the model's uncertainty: +-2 standard errors, "
                  "at least +-10 %", f"samples = {samples}"]
        for k, (lo, hi) in vary.items():
            lines += ["", f'[tune.robust.vary."{k}"]', 'dist = "uniform"',
                      f"low = {_fmt(lo)}", f"high = {_fmt(hi)}"]
    lines += ["", "[tune.baselines]", "rule_k = [3.0, 5.0, 10.0]", ""]
    return "\n".join(lines)

"""Markdown reports and JSON-ready dicts of results (no computation, no figures)."""

from __future__ import annotations

import numpy as np

__all__ = ["metrics_dict", "tune_report_md", "rate_report_md", "robustness_md", "pid_md"]


def metrics_dict(metrics):
    """Every field of a metrics pytree as a number or list."""
    out = {}
    for name in metrics.__dataclass_fields__:
        v = np.asarray(getattr(metrics, name))
        out[name] = v.item() if v.ndim == 0 else v.tolist()
    return out


def scenarios_md(rows) -> list:
    """A table of each scenario's own tracking measure (a ``[[scenario]]`` list only)."""
    have = [(r[0], r[1]) for r in rows if "scenarios" in r[1]]
    if not have:
        return []
    scs = have[0][1]["scenarios"]
    normalized = any(s.get("scale", 1.0) != 1.0 for s in scs.values())
    lines = ["", "Per scenario (batch mean of each scenario's own measure, unweighted; the "
             "objective counts each as weight x measure" + (" / its value at the start (the "
                                                            "divisor in the header)"
                                                            if normalized else "") + "):", "",
             "| method | " + " | ".join(f"{n} ({s['measure'].upper()}, weight {s['weight']:g}"
                                       + (f", / {s['scale']:.4g}" if normalized else "") + ")"
                                       for n, s in scs.items()) + " |",
             "|---" * (len(scs) + 1) + "|"]
    for name, d in have:
        lines.append(f"| {name} | " + " | ".join(_scenario_cell(d["scenarios"][n])
                                                 for n in scs) + " |")
    if any((d["scenarios"][n].get("saturated_s") or 0) > 0 for _, d in have for n in scs):
        lines += ["", "(sat. t s): the longest time a run of that scenario spent at a control "
                  "limit."]
    final = have[0][1] if have[0][0].startswith("final") else None
    start = next((d for name, d in have if name == "initial"), None)
    if final is not None and start is not None:
        for n in scs:
            a, b = final["scenarios"][n]["tracking"], start["scenarios"][n]["tracking"]
            if a > b:
                lines += ["", f"Warning: scenario {n!r} ends worse than at the start "
                          f"({scs[n]['measure'].upper()} {a:.5g} against {b:.5g}): the "
                          "objective traded it for the others; raise its weight"
                          + ("" if normalized else " or normalize the scenarios ([tune.cost] "
                             "normalize = \"start\")") + "."]
    return lines


def _scenario_cell(s) -> str:
    sat = s.get("saturated_s")
    return f"{s['tracking']:.5g}" + (f" (sat. {sat:.3g} s)" if sat else "")


def tune_report_md(spec, res, problem) -> str:
    """The ``report.md`` of a tuning run: every method's parameters and costs, the verdict."""
    names = res.names
    how = res.final.get("adopted_from") or ("gradient, " + (res.solver or problem.cfg.optimizer))
    rows = [(f"final ({how})", res.final, res.simulations),
            ("initial", res.initial, problem.sims_per_eval)]
    rows += [(k, v, v.get("simulations", "")) for k, v in res.baselines.items()
             if k != "initial"]
    lines = [f"# jadrc autotune report: {spec.source}", "",
             f"Objective: {problem.cfg.cost.tracking.upper()} of the noise-free loop x "
             f"{problem.cfg.cost.tracking_weight:g} + noise-induced control "
             f"{problem.cfg.cost.noise_measure} x {problem.cfg.cost.noise_weight:g} + effort x "
             f"{problem.cfg.cost.effort_weight:g}; aggregate {problem.cfg.robust.aggregate} over "
             f"{problem.S} plant(s); diverged runs cost {problem.penalty:g}.",
             f"Gradient mode: {res.mode}; wall time {res.wall_s:.1f} s; "
             f"{'INTERRUPTED, best so far; ' if res.interrupted else ''}"
             f"{len(res.history)} iterations.", "",
             *[f"Note: {n}." for n in problem.notes], *([""] if problem.notes else []),
             "| method | " + " | ".join(names) + " | objective | tracking | noise | diverged runs "
             "| simulations |",
             "|---" * (len(names) + 6) + "|"]
    for name, d, n in rows:
        vals = " | ".join(f"{d['params'][k]:.4g}" for k in names)
        lines.append(f"| {name} | {vals} | {d['cost']:.6g} | {d['tracking']:.5g} | "
                     f"{d['noise']:.4g} | {d['diverged_runs']} | {n} |")
    if not res.baselines:
        lines += ["", f"Final objective {res.final['cost']:.6g}; no baselines were run"
                  f"{' (interrupted)' if res.interrupted else ''}."]
    else:
        best_base = min(v["cost"] for v in res.baselines.values())
        verdict = ("the gradient run is best" if res.final["cost"] < best_base
                   else "a baseline is as good or better")
        lines += ["", f"Final objective {res.final['cost']:.6g}; best baseline {best_base:.6g}: "
                  f"{verdict}."]
    lines += stages_md(res)
    if res.final.get("adopted_from"):
        lines += ["", f"The baseline {res.final['adopted_from']!r} beat every point the tuner's "
                  "stages evaluated: it is the final point."]
    for n, side in res.final.get("on_bound", {}).items():
        lines += ["", f"Warning: {n} ended at its {side} bound "
                  f"{res.final['params'][n]:.4g}: the box, not the process, may limit the "
                  "answer; widen [tune.bounds]."]
    if res.final["diverged_runs"] == problem.S:
        lines += ["", f"**NO USABLE TUNING: every run of the final point diverged "
                  f"({problem.S} of {problem.S}).** Its tracking measure is the divergence "
                  "penalty of jadrc.sim.metrics, not a tracking error. Check the sign and size "
                  "of b0, [tune.bounds] and wo/wc."]
    elif res.final["diverged_runs"]:
        lines += ["", f"Warning: {res.final['diverged_runs']} of {problem.S} runs of the final "
                  "point diverged."]
    sat = res.final.get("saturated_s")
    if sat:
        lines += ["", f"The final point's runs spent up to {sat:.4g} s at a control limit "
                  "(u_min / u_max)."]
    rob_f = res.final.get("robustness") or {}
    if rob_f.get("available") and not rob_f.get("stable"):
        lines += ["", "**THE FINAL LOOP IS UNSTABLE by the linear analysis of the nominal plant: "
                  "not a usable controller** (jadrc export refuses it). Check b0 first (its "
                  "sign must be the plant's input gain's), then the sample time and "
                  "[tune.bounds]."]
    if "hand_tuned" in res.baselines:
        h = res.baselines["hand_tuned"]
        better = (res.final["tracking"] < h["tracking"]) and (res.final["noise"] <= h["noise"])
        verdict = "lower tracking error at lower noise" if better else "not dominating"
        lines.append(f"Against the hand tuning: tracking {res.final['tracking']:.5g} vs "
                     f"{h['tracking']:.5g}, noise-induced control {res.final['noise']:.4g} vs "
                     f"{h['noise']:.4g}: {verdict}.")
    refs = [(k, v) for k, v in getattr(res, "references", {}).items()]
    lines += scenarios_md(rows + [(k, v) for k, v in refs])
    lines += robustness_md(rows + [(k, v) for k, v in refs])
    lines += constraints_md(rows + [(k, v) for k, v in refs])
    lines += pid_md(res)
    scs = getattr(spec, "scenarios", ())
    more = "".join(f", responses.{sc.name}.png" for sc in scs[1:])
    first = f" (scenario {scs[0].name!r})" if len(scs) > 1 else ""
    rob = res.final.get("robustness", {})
    drawn = ", robustness.png" if rob.get("available") and not rob.get("mimo") else ""
    lines += ["", f"Figures: loss.png, responses.png{first}{more}, tradeoff.png{drawn}.", ""]
    return "\n".join(lines)


def stages_md(res) -> list:
    """The auto tuner's stages: what each evaluated and reached, in how many simulations."""
    st = getattr(res, "stages", {}) or {}
    if not st:
        return []
    lines = ["", "Stages of the auto tuner:", ""]
    if "start" in st:
        s = st["start"]
        fin = s.get("final_cost")
        lines.append(f"- local stage from the start: {s['method']}"
                     + (f" from {s['start_cost']:.6g}" if s.get("start_cost") is not None else "")
                     + (f" to {fin:.6g}" if fin is not None else "")
                     + f" ({s['simulations']} simulations, {s['seconds']:.2f} s)")
    if "search" in st:
        s = st["search"]
        lines.append(f"- global stage: {s['evaluated']} candidates ({s['population']} "
                     f"space-filling, {s['generations']} CMA-ES generations), "
                     f"{s['analysed']} analysed, best {s['best_cost']:.6g} "
                     f"({s['simulations']} simulations, {s['seconds']:.2f} s)")
    if "polish" in st:
        s = st["polish"]
        lines.append(f"- batched polish: {s['starts']} starts x {s['iterations']} iterations, "
                     f"best {min(s['final_costs']):.6g} ({s['simulations']} simulations, "
                     f"{s['seconds']:.2f} s)")
    if "local" in st:
        s = st["local"]
        fin = s.get("final_cost")
        lines.append(f"- local stage from the best polished point: {s['method']} from "
                     f"{s['start_cost']:.6g}" + (f" to {fin:.6g}" if fin is not None else "")
                     + f" ({s['simulations']} simulations, {s['seconds']:.2f} s)")
    return lines


def constraints_md(rows) -> list:
    """The ``[tune.robustness]`` constraints at every point: bound, worst case, met."""
    have = [(name, d["constraints"]) for name, d, *_ in rows if d.get("constraints")]
    if not have:
        return []
    names = list(have[0][1])
    head = " | ".join(f"{n} {'<=' if have[0][1][n]['sense'] == 'max' else '>='} "
                      f"{have[0][1][n]['bound']:g}" for n in names)
    out = ["", "Constraints [tune.robustness] (worst case over the plant batch; enforced: the "
           "final point meets them or the run exits 4):", "",
           f"| method | {head} |", "|---" * (len(names) + 1) + "|"]
    for name, c in have:
        cells = " | ".join(("none" if c[n]["value"] is None else f"{c[n]['value']:.4g}")
                           + ("" if c[n]["met"] else " NOT MET") for n in names)
        out.append(f"| {name} | {cells} |")
    return out


def pid_md(res) -> list:
    """The PID references (SIMC and tuned PID) and the plain verdict against the tuned ADRC."""
    refs = getattr(res, "references", {}) or {}
    skipped = getattr(res, "references_skipped", {}) or {}
    if not refs:
        return ["", f"PID references: not run ({'; '.join(skipped.values())})."] if skipped \
            else []
    out = ["", "PID references on the same objective (scenario, plant batch, noise keys), with "
           "the ADRC's limits and sample time:", "",
           "| reference | kp | ki | kd | objective | tracking | Ms | gain margin | phase margin "
           "(deg) | simulations |", "|---" * 10 + "|"]
    for k, e in refs.items():
        r = e.get("robustness", {})
        ms = f"{r['ms']:.3g}" if r.get("available") else "n/a"
        out.append(f"| {k} | {e['params']['kp']:.4g} | {e['params']['ki']:.4g} | "
                   f"{e['params']['kd']:.4g} | {e['cost']:.6g} | {e['tracking']:.5g} | {ms} | "
                   f"{_num(r.get('gain_margin'), '.3g')} | {_num(r.get('phase_margin'), '.3g')} "
                   f"| {e.get('simulations', '')} |")
    rule = refs.get("simc_pid", {}).get("simc")
    if rule:
        tau = ", ".join(f"{n} = {rule[n]:.4g} s" for n in ("tau1", "tau2") if rule[n])
        out += ["", f"SIMC (Skogestad 2003, tau_c = theta): half-rule {rule['model']} model K = "
                f"{rule['K']:.4g}, {tau + ', ' if tau else ''}theta = {rule['theta']:.4g} s "
                f"(dt/2 included); {rule['form']} {rule['formulas']}: K_c = {rule['kc']:.4g}, "
                f"T_i = {rule['ti']:.4g} s, T_d = {rule['td']:.4g} s."]
    f = res.final
    fr = f.get("robustness", {})
    pp = getattr(res, "reference_problem", None)
    cost = pp.cfg.cost if pp is not None else None
    wt, wn = (cost.tracking_weight, cost.noise_weight) if cost else (1.0, 0.0)

    def perf(e):  # the objective's tracking and noise terms, without any constraint penalty
        return wt * e["tracking"] + wn * e["noise"]

    for k, e in refs.items():
        er = e.get("robustness", {})
        if not (fr.get("available") and er.get("available")):
            continue
        better = perf(f) < perf(e)
        robust = fr["ms"] <= er["ms"] * (1 + 1e-3)
        if better and robust:
            verdict = "the tuned ADRC BEATS it at equal or better robustness"
        elif better:
            verdict = "the tuned ADRC performs better, but at a higher sensitivity peak"
        elif robust:
            verdict = "the tuned ADRC does NOT beat it (it is only more robust)"
        else:
            verdict = "the tuned ADRC does NOT beat it, and is less robust"
        out.append(f"Against {k}: performance (tracking and noise terms, no penalty) "
                   f"{perf(f):.5g} vs {perf(e):.5g}, Ms {fr['ms']:.3g} vs {er['ms']:.3g}: "
                   f"{verdict}.")
    return out


def _num(v, fmt):
    return "none" if v is None else format(v, fmt)


def robustness_md(rows) -> list:
    """The robustness table of ``(name, entry, ...)`` rows whose entries carry ``robustness``."""
    have = [(name, d["robustness"]) for name, d, *_ in rows
            if d.get("robustness", {}).get("available")]
    if not have:
        why = next((d.get("robustness", {}).get("reason") for _, d, *_ in rows
                    if "robustness" in d), None)
        return ["", "Robustness: not available" + (f" ({why})." if why else ".")]
    first = have[0][1]
    r = first["operating_point"]["r"] if first["linearized"] else 0.0
    r = f"{r:g}" if not isinstance(r, list) else "[" + ", ".join(f"{v:g}" for v in r) + "]"
    where = (f"the nominal plant linearized at the final reference's equilibrium (r = {r}, "
             "disturbance 0)" if first["linearized"]
             else "the nominal plant (exact sampled-data loop)")
    if first.get("scheduled"):
        where += (" with the schedule frozen there (the frozen-parameter view: the fixed "
                  "controller the schedule gives at that operating point)")
    if first.get("mimo"):
        where += (" (MIMO: Ms and Mt are the larger of the multivariable peak (largest "
                  "singular value, diagonally scaled so that it reads the same in any output "
                  "units) and every loop's own with the other loops closed, the noise gain the "
                  "larger of the unscaled peak and every loop's; "
                  "the margins are the smallest loop's; each loop in result.json)")
    out = ["", f"Robustness of each tuning with {where}; practice asks for Ms <= 2, gain "
           "margin >= 2 and phase margin >= 45 deg:", "",
           "| method | Ms | Mt | gain margin | phase margin (deg) | delay margin (s) | "
           "noise gain peak \\|CS\\| | wo/wc | closed loop |", "|---" * 9 + "|"]
    flags = []
    for name, r in have:
        ratio = r.get("wo_over_wc")
        out.append(f"| {name} | {r['ms']:.3g} | {r['mt']:.3g} | {_num(r['gain_margin'], '.3g')} "
                   f"| {_num(r['phase_margin'], '.3g')} | {_num(r['delay_margin'], '.3g')} | "
                   f"{r['noise_gain']:.3g} | {_num(ratio, '.3g')} | "
                   f"{'stable' if r['stable'] else 'UNSTABLE'} |")
        if ratio is not None and ratio < 1:
            flags.append(f"{name}: wo < wc (wo/wc = {ratio:.3g}): the observer is slower than "
                         "the loop it serves")
    if not first["plant_stable"]:
        out += ["", "The plant (linearized) is open-loop unstable: its gain margin is a lower "
                "one (the loop tolerates gain reductions down to that factor)."]
    out += [""] + [f"Flag: {f}." for f in flags] if flags else []
    return out


def rate_report_md(res) -> str:
    """The ``report.md`` of a MEMS rate-estimator tuning run (``res``: its ``result.json``)."""
    names = res["parameters"]
    diss = res["baselines"]["dissertation"]
    lines = [f"# jadrc autotune report: {res['spec']} (MEMS rate estimator)", "",
             "Objective: mean over the runs of the mean-square instantaneous rate error after "
             f"t_rate; {res['iterations']} iterations in {res['wall_s']:.1f} s.", "",
             "| estimator | filter | " + " | ".join(names) + " | objective | mean RMS "
             "err. (%) | max peak err. (%) | diverged runs |",
             "|---" * (len(names) + 6) + "|"]
    est = res["estimator"]
    structure = f"{est['stages']} stages" + (" + notch" if est.get("notch") else "")
    rows = [("dissertation", "2 stages", diss), ("initial", structure, res["initial"]),
            ("tuned", structure, res["final"])]
    for name, filt, summ in rows:
        vals = " | ".join(f"{summ['params'].get(k, float('nan')):.4g}" for k in names)
        lines.append(f"| {name} | {filt} | {vals} | {summ['objective']:.4g} | "
                     f"{summ['mean_rms_err_pct']:.3f} | {summ['max_peak_err_pct']:.3f} | "
                     f"{summ['diverged_runs']} |")
    lines += ["", "Per run (tuned | dissertation): RMS / peak instantaneous error in % of the "
              "rate amplitude.", "", "| f_rate | plant | tuned RMS | tuned peak | diss. RMS | "
              "diss. peak |", "|---|---|---|---|---|---|"]
    for a, b in zip(res["final"]["runs"], diss["runs"]):
        lines.append(f"| {a['frate']:g} Hz | {a['plant']} | {a['rate_rms_err_pct']:.3f} | "
                     f"{a['rate_peak_err_pct']:.3f} | {b['rate_rms_err_pct']:.3f} | "
                     f"{b['rate_peak_err_pct']:.3f} |")
    lines += ["", "lead is in units of tau.  Figures: loss.png, rate.png.", ""]
    return "\n".join(lines)

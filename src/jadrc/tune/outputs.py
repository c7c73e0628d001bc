"""The outputs of ``jadrc autotune``: ``result.json``, ``report.md`` and the figures."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..io import files
from ..io.reports import tune_report_md
from ..sim.closed_loop import simulate

__all__ = ["write_tuning", "warm_up"]


def warm_up(spec, problem):
    """Do ahead what :func:`write_tuning` pays for at its start (``autotune(background=...)``
    runs it while the gradient run runs): matplotlib imported and its fonts and math-text
    parser loaded (a small log-axis figure drawn to memory), the response simulation compiled
    (the tuner's controller structure at its initial values; the figures' runs differ in values
    only)."""
    import io

    import jax

    from ..io import plotting

    fig, ax = plotting._subplots(figsize=(2, 2))
    ax.loglog([1e-3, 1e3], [1e-2, 1e2], label="w")
    ax.set_xlabel("frequency (rad/s)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(io.BytesIO(), format="png", dpi=30)
    ctrl = problem.controller(np.exp(np.asarray(problem.z_of({}))))
    for sc in spec.scenarios or (None,):
        kw = spec.sim_kwargs if sc is None else sc.sim_kwargs
        jax.block_until_ready(simulate(spec.plant, ctrl, **kw))


def write_tuning(out, spec, res, problem, *, figures: bool = True, tag: str = ""):
    """Write the result of :func:`jadrc.tune.autotune` on ``problem`` (its
    :class:`~jadrc.tune.Problem`) to ``out``: ``result.json``, ``report.md`` and (``figures``)
    ``loss.png``, ``tradeoff.png`` and ``responses.png`` (the nominal plant, noise on; with a
    ``[[scenario]]`` list, the first scenario, and ``responses.<name>.png`` each other one).  With
    ``tag`` (e.g. ``"interrupted"``) the names carry it: ``result.interrupted.json``.
    """
    out = Path(out)

    def named(n):
        stem, dot, ext = n.rpartition(".")
        return f"{stem}.{tag}.{ext}" if tag else n

    files.atomic_write_json(out / named("result.json"), {
        **res.as_json(), "spec": {"source": spec.source, "toml": spec.text}})
    if figures:
        from ..io import plotting

        # the response runs and the loop analysis (JAX and numpy, which release Python's lock)
        # computed in a thread while the first two figures are drawn (matplotlib: this thread)
        from ..io.xla_cache import serialize_compiles

        serialize_compiles()
        scenarios = spec.scenarios or (None,)
        with ThreadPoolExecutor(1, thread_name_prefix="jadrc-outputs") as pool:
            work = pool.submit(lambda: (_responses(spec, res, problem, scenarios),
                                        _loops(spec, res, problem)))
            files.atomic_savefig(plotting.plot_loss(res), out / named("loss.png"), dpi=110)
            fig = plotting.plot_tradeoff(res, skip_cost=problem.penalty)
            files.atomic_savefig(fig, out / named("tradeoff.png"), dpi=110)
            runs, loops = work.result()  # its exception, if any, raised here
        for j, (sc, sims) in enumerate(zip(scenarios, runs)):  # one figure per scenario
            title = "nominal plant, scenario noise on"
            fname = "responses.png"
            if len(scenarios) > 1:
                title = f"scenario {sc.name!r}: {title}"
                fname = "responses.png" if j == 0 else f"responses.{sc.name}.png"
            fig = plotting.plot_response(sims, title=title, time_unit=spec.plant.time_unit)
            files.atomic_savefig(fig, out / named(fname), dpi=110)
        if loops:
            fig = plotting.plot_robustness(loops, title="robustness (nominal plant"
                                           + (", linearized)" if res.final["robustness"]
                                              .get("linearized") else ")"),
                                           ms_bound=problem.cfg.robustness.ms or 2.0,
                                           bound_label="the ms constraint"
                                           if problem.cfg.robustness.ms else
                                           "usual upper limit")
            files.atomic_savefig(fig, out / named("robustness.png"), dpi=110)
    files.atomic_write_text(out / named("report.md"), tune_report_md(spec, res, problem))


def _responses(spec, res, problem, scenarios) -> list:
    """Per scenario, ``{name: SimResult}`` of the initial, final and baseline points (and the
    PID references), the final one last (drawn on top)."""
    runs = {"initial": res.initial["params"], "final": res.final["params"]}
    for k, v in res.baselines.items():
        if k != "initial" and v["diverged_runs"] == 0 and (
                k == "hand_tuned" or k.startswith("rule") or k in ("nelder_mead", "cmaes")):
            runs[k] = v["params"]
    ctrls = {name: problem.controller(np.exp(np.asarray(problem.z_of(params))))
             for name, params in runs.items()}
    pp = res.reference_problem
    for name, e in res.references.items():  # the PID references, before the final run
        if e["diverged_runs"] == 0 and pp is not None:
            ctrls[name] = pp.controller(np.exp(np.asarray(pp.z_of(e["params"]))))
    ctrls["final"] = ctrls.pop("final")  # drawn last: on top
    out = []
    for sc in scenarios:
        kw = spec.sim_kwargs if sc is None else sc.sim_kwargs
        out.append({name: simulate(spec.plant, ctrl, **kw) for name, ctrl in ctrls.items()})
    return out


def _loops(spec, res, problem) -> dict:
    """The loops of the initial point, the best baseline and the final point (drawn last)."""
    from ..analysis.robustness import analyse
    from .result import operating_point

    pick = [("initial", res.initial)]
    base = {k: v for k, v in res.baselines.items() if k != "initial"
            and v.get("robustness", {}).get("available")}
    if base:
        k = min(base, key=lambda k: base[k]["cost"])
        pick.append((f"best baseline: {k}", base[k]))
    pp = res.reference_problem
    for k, e in res.references.items():
        if pp is not None and e.get("robustness", {}).get("available"):
            pick.append((k, e))
    pick.append(("final", res.final))
    loops = {}
    r_op = operating_point(spec)
    for name, e in pick:
        if not e.get("robustness", {}).get("available"):
            continue
        prob = pp if e.get("controller") == "pid" else problem
        ctrl = prob.controller(np.exp(np.asarray(prob.z_of(e["params"]))))
        la, _ = analyse(ctrl, spec.plant, r_op)
        if la is not None:
            loops[name] = la
    return loops

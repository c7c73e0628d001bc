"""The outputs of ``jadrc autotune`` on a ``[gyro]`` spec (the MEMS rate estimator)."""

from __future__ import annotations

from pathlib import Path

from ...io import files
from ...io.reports import rate_report_md
from ...plants import MEMSGyro
from ...tune.result import TuneResult
from .loop import simulate_gyro

__all__ = ["write_rate_tuning"]


def write_rate_tuning(out, spec, res: TuneResult, problem, *, figures: bool = True):
    """Write ``result.json``, ``report.md`` and (``figures``) ``loss.png`` and ``rate.png`` (the
    dissertation's and the tuned estimator at the highest rate frequency)."""
    out = Path(out)
    data = res.as_json()
    files.atomic_write_json(out / "result.json", data)
    if figures:
        from ...io import plotting

        files.atomic_savefig(plotting.plot_rate_loss(res.history), out / "loss.png", dpi=110)
        f_hi = max(spec.frates)
        perturbed = "perturbed" in spec.plants
        plant = MEMSGyro.perturbed(f_rate=f_hi) if perturbed else MEMSGyro(f_rate=f_hi)
        runs = {}
        for name, e in (("dissertation", res.baselines["dissertation"]["estimator"]),
                        ("tuned", res.final["estimator"])):
            ctrl, est = problem.build(e)
            runs[name] = simulate_gyro(plant, ctrl, est, t_final=spec.t_final,
                                       noise=problem.noise, key=problem.keys[0], save_every=10,
                                       t_rate=spec.t_rate)
        fig = plotting.plot_rate(runs, spec.t_rate, title=f"{f_hi:g} Hz, "
                                 f"{'perturbed' if perturbed else 'nominal'} plant")
        files.atomic_savefig(fig, out / "rate.png", dpi=110)
    files.atomic_write_text(out / "report.md", rate_report_md(data))

"""The outcome of a tuning run (every tuner returns a :class:`TuneResult`)."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["TuneResult", "entry"]


@dataclass
class TuneResult:
    """Initial, final and baseline points (``{params, cost, ...}`` dicts), the iteration
    history, the simulation count and wall time; ``interrupted`` after Ctrl-C (best so far)."""

    names: list
    initial: dict
    final: dict
    baselines: dict
    history: list
    simulations: int
    wall_s: float
    interrupted: bool = False
    starts: list = field(default_factory=list)
    evaluated: list = field(default_factory=list)  # (method, params, cost, tracking, noise)
    mode: str = "reverse"

    def as_json(self):
        return {"initial": self.initial, "final": self.final, "baselines": self.baselines,
                "history": self.history, "simulations": self.simulations, "wall_s": self.wall_s,
                "interrupted": self.interrupted, "parameters": self.names,
                "gradient_mode": self.mode, "starts": self.starts}


def entry(problem, z, J, summ, sims=None):
    """A JSON-ready summary of the point ``z`` with cost ``J`` and summary ``summ``."""
    d = {"params": problem.params(z), "cost": J, "tracking": summ["tracking"],
         "noise": summ["noise"], "diverged_runs": summ["diverged"]}
    if sims is not None:
        d["simulations"] = sims
    return d



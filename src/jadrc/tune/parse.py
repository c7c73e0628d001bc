"""The ``[tune]`` table of a spec -> :class:`~jadrc.tune.config.TuneConfig` (the TOML reader;
the dataclasses check their values themselves, :meth:`~jadrc.tune.config.TuneConfig.resolved`
against the plant and the controller)."""

from __future__ import annotations

from .._params import param_names
from .._schema import SpecError, check_table
from .config import (
    BASELINE_KEYS,
    COST_KEYS,
    ROBUST_KEYS,
    ROBUSTNESS_KEYS,
    TUNE_KEYS,
    BaselineConfig,
    CostConfig,
    LoopConstraintsConfig,
    PlantBatchConfig,
    TuneConfig,
)

__all__ = ["parse_tune_table"]


def parse_tune_table(data, *, plant, controller, has_noise) -> TuneConfig:
    """Validate the ``[tune]`` table of a spec into a :class:`TuneConfig` (``plant`` names the
    parameters ``tune.robust.vary`` may vary: its scalar leaves), resolved against the plant and
    the controller (:meth:`TuneConfig.resolved`)."""
    if not isinstance(data, dict):
        raise SpecError("tune: must be a table")
    sub = ("bounds", "init", "constraints", "cost", "robust", "baselines", "robustness")
    raw = {k: v for k, v in data.items() if k not in sub}
    if "params" not in raw:
        raise SpecError("tune.params: required, e.g. params = [\"wc\", \"wo\"]")
    names = raw.pop("params")
    leaves = param_names(controller)
    if (not isinstance(names, list) or not names
            or not all(isinstance(n, str) for n in names)):
        raise SpecError(f"tune.params: must be a non-empty list of names from {leaves}, "
                        f"got {names!r}")
    for n in names:
        if n not in leaves:
            raise SpecError(f"tune.params: {n!r} is not a scalar controller leaf; allowed: "
                            f"{', '.join(leaves)}")
    kw = check_table("tune", raw, {k: v for k, v in TUNE_KEYS.items() if k != "params"})
    cost = CostConfig(**check_table("tune.cost", data.get("cost", {}), COST_KEYS))
    cfg = TuneConfig(params=names, bounds=data.get("bounds", {}), init=data.get("init", {}),
                     constraints=data.get("constraints", []), cost=cost,
                     robust=_robust(data.get("robust", {})),
                     baselines=_baselines(data.get("baselines", {})),
                     robustness=_robustness(data.get("robustness", {})), **kw)
    return cfg.resolved(plant=plant, controller=controller, has_noise=has_noise)


def _robustness(data) -> LoopConstraintsConfig:
    return LoopConstraintsConfig(**check_table("tune.robustness", data, ROBUSTNESS_KEYS))


def _robust(rdata) -> PlantBatchConfig:
    if not isinstance(rdata, dict):
        raise SpecError("tune.robust: must be a table")
    rkw = check_table("tune.robust", {k: v for k, v in rdata.items() if k != "vary"},
                      ROBUST_KEYS)
    return PlantBatchConfig(vary=rdata.get("vary", {}), **rkw)


def _baselines(bl) -> BaselineConfig:
    if not isinstance(bl, dict):
        raise SpecError("tune.baselines: must be a table")
    bkw = check_table("tune.baselines", {k: v for k, v in bl.items() if k != "hand"},
                      {k: v for k, v in BASELINE_KEYS.items() if k != "hand"})
    return BaselineConfig(hand=bl.get("hand"), **bkw)

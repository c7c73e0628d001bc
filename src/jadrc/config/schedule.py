"""``[controller.schedule]``: gain scheduling of the spec's LADRC or DDC
(:class:`jadrc.control.schedule.Scheduled`)."""

from __future__ import annotations

from .._schema import MATRIX, NONNEG, NUMLIST, Choice, SpecError, check_table, check_value
from ..control.schedule import Scheduled
from ._build import construct

__all__ = ["SCHEDULE_KEYS", "parse_schedule"]

SCHEDULE_KEYS = {
    "variable": (Choice("reference", "output"), "reference",
                 "the scheduling variable: each loop's own reference, or its measured output"),
    "tau": (NONNEG, 0.0, "low-pass time constant of the scheduling variable (0: unfiltered)"),
    "knots": (f"{NUMLIST} (one loop) or {MATRIX} (a row per loop of a DDC)", None,
              "the scheduling variable's values, strictly increasing (required)"),
    "wc": ("like knots", None, "wc at each knot (interpolated linearly in log wc)"),
    "wo": ("like knots", None, "wo at each knot"),
    "b0": ("like knots", None, "b0 at each knot (one sign per loop)"),
}


def parse_schedule(raw, base):
    """The spec's controller ``base`` with the schedule of the table ``raw``."""
    c = check_table("controller.schedule", raw,
                    {k: SCHEDULE_KEYS[k] for k in ("variable", "tau")},
                    extra=("knots", "wc", "wo", "b0"))
    kind = MATRIX if base.n_outputs > 1 else NUMLIST
    if "knots" not in raw:
        raise SpecError("controller.schedule.knots: required (" + SCHEDULE_KEYS["knots"][2] + ")")
    vals = {k: check_value(f"controller.schedule.{k}", kind, raw[k])
            for k in ("knots", "wc", "wo", "b0") if k in raw}
    tables = {k: v for k, v in vals.items() if k != "knots"}
    if not tables:
        raise SpecError("controller.schedule: give at least one of wc, wo, b0 (a value per "
                        "knot)")
    return construct("controller.schedule", Scheduled, base=base, knots=vals["knots"],
                     tables=tables, variable=c["variable"], tau=c["tau"])

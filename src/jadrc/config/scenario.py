"""``[scenario]`` keys and parsing: defined in :mod:`jadrc.sim.scenario` (the tuner and the
sweep build scenarios from Python objects too), re-exported here for the spec layer."""

from ..sim.scenario import NAME_RE as NAME_RE
from ..sim.scenario import NOISE_KEYS as NOISE_KEYS
from ..sim.scenario import SCENARIO_KEYS as SCENARIO_KEYS
from ..sim.scenario import SIGNAL_KEYS as SIGNAL_KEYS
from ..sim.scenario import Scenario as Scenario
from ..sim.scenario import parse_signal as parse_signal
from ..sim.scenario import scenario_items as scenario_items

__all__ = ["Scenario", "parse_signal", "scenario_items"]

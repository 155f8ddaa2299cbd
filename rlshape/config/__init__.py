"""The recipes' configs: their layout (:mod:`rlshape.config.keys`: key groups, old
names, defaults) and their validation (:mod:`rlshape.config.checks`: one rule per key
and the checks between keys, every problem reported at once)."""
from rlshape.config.checks import (LOGGER_BACKENDS, RANGES, device_problem, range_problems,
                                   validate_config)
from rlshape.config.keys import (ALIASES, DEFAULTS, FIT_KEYS, POTENTIAL_KINDS, REMOVED, lookup,
                                 regroup_config, rename_overrides, setting)

__all__ = ["ALIASES", "DEFAULTS", "FIT_KEYS", "LOGGER_BACKENDS", "POTENTIAL_KINDS", "RANGES", "REMOVED",
           "device_problem", "lookup", "range_problems", "regroup_config", "rename_overrides",
           "setting", "validate_config"]

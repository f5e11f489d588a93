"""The catching skill: relative-state demonstrations (this slice), model and simulation (next)."""

from .demonstrations import (
    CatchDemonstration,
    demonstrations_fan,
    load_demonstrations,
    minimum_jerk_catch,
    relative_states,
    save_demonstrations,
)

__all__ = [
    "CatchDemonstration",
    "minimum_jerk_catch",
    "demonstrations_fan",
    "relative_states",
    "save_demonstrations",
    "load_demonstrations",
]

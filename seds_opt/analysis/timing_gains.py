"""The timing loop's analysis, split by job; this module keeps the old import path of its public names.

- :mod:`seds_opt.analysis.timing_loop`: the loop mathematics (polynomial, poles, margins, stable region,
  operating point), with the loop model in its docstring;
- :mod:`seds_opt.analysis.timing_experiments`: simulated experiments (Fig. 4, braking, gain pairs);
- :mod:`seds_opt.analysis.timing_bench`: the duration-prediction benchmark;
- :mod:`seds_opt.analysis.timing_report`: the report (``seds-opt timing-report``).
"""

from __future__ import annotations

from .timing_bench import bench_duration_prediction  # noqa: F401
from .timing_experiments import (  # noqa: F401
    PAPER_FIG4,
    braking_catch_point,
    fig4_catch_point,
    fig4_catch_time,
    fig4_with_noise,
    operating_points,
    reference_catch,
    simulate_gain_pair,
    small_signal_gain_pair,
)
from .timing_loop import (  # noqa: F401
    closed_loop_poles,
    closed_loop_polynomial,
    control_poles,
    critical_gain,
    loop_margins,
    loop_transfer,
    operating_point,
    stable_region,
    unstable_until,
)
from .timing_report import write_timing_report  # noqa: F401

__all__ = [
    "closed_loop_polynomial",
    "closed_loop_poles",
    "loop_transfer",
    "control_poles",
    "loop_margins",
    "stable_region",
    "critical_gain",
    "operating_point",
    "unstable_until",
    "PAPER_FIG4",
    "operating_points",
    "simulate_gain_pair",
    "small_signal_gain_pair",
    "fig4_catch_time",
    "reference_catch",
    "fig4_with_noise",
    "braking_catch_point",
    "fig4_catch_point",
    "bench_duration_prediction",
    "write_timing_report",
]

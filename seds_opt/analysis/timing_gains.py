"""The timing loop's analysis, split by job; this module keeps the old import path of its public names.

- :mod:`seds_opt.analysis.timing_loop`: the loop mathematics (polynomial, poles, margins, stable region,
  operating point), with the loop model in its docstring;
- :mod:`seds_opt.analysis.timing_experiments`: simulated experiments (Fig. 4, braking, gain pairs);
- :mod:`seds_opt.analysis.timing_bench`: the duration-prediction benchmark;
- :mod:`seds_opt.analysis.timing_report`: the report (``seds-opt timing-report``).
"""

from __future__ import annotations

from . import timing_bench, timing_experiments, timing_loop, timing_report
from .timing_bench import *  # noqa: F403
from .timing_experiments import *  # noqa: F403
from .timing_loop import *  # noqa: F403
from .timing_report import *  # noqa: F403

__all__ = [*timing_loop.__all__, *timing_experiments.__all__, *timing_bench.__all__, *timing_report.__all__]

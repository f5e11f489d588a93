"""Fit every LASA single-pattern shape once (K = 6) with one learner in this process, one BLAS thread.

For whole-process timings of the fit (imports and data loading included), e.g. two versions of the
code against each other run by run: ``/usr/bin/time -v python scripts/bench_fit_process.py learned``.
"""

from __future__ import annotations

import argparse

from threadpoolctl import threadpool_limits

from seds_opt.data.lasa import LASA_SINGLE_PATTERN_SHAPES, lasa_demonstrations
from seds_opt.seds import SEDS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("lyapunov", choices=["identity", "learned"])
    parser.add_argument("--K", type=int, default=6)
    args = parser.parse_args()
    demos = [lasa_demonstrations(s, [0, 1, 2, 3], subsample=2) for s in LASA_SINGLE_PATTERN_SHAPES]
    with threadpool_limits(1):
        for d in demos:
            SEDS(args.K, lyapunov=args.lyapunov).fit(d.X, d.X_dot, starts=d.starts, groups=d.groups)


if __name__ == "__main__":
    main()

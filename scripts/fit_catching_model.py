"""Fit the default 2-D catching model shipped with the package.

Usage::

    python scripts/fit_catching_model.py [--out seds_opt/resources/catching_2d.json]

Demonstrations: the minimum-jerk synthetic demonstrator (``seds_opt.catching``) from a common
start, objects leaving in 8 directions at 0.1, 0.2 and 0.3 m/s (Fig. 2(a) of the paper), sampled at
50 Hz. Model: SEDS (MSE, K = 4 as in the paper) on the relative state ``[x, x_dot]`` (4-D).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from seds_opt.catching import demonstrations_fan, relative_states, save_demonstrations
from seds_opt.seds import SEDS


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="seds_opt/resources/catching_2d.json")
    p.add_argument("--demos", default="seds_opt/resources/catching_demos_2d.npz")
    p.add_argument("--K", type=int, default=4)
    args = p.parse_args(argv)
    demos = demonstrations_fan(speeds=(0.1, 0.2, 0.3), directions_deg=tuple(range(0, 360, 45)), rate=50.0)
    save_demonstrations(args.demos, demos)
    pairs = [relative_states(d) for d in demos]
    X = np.vstack([a for a, _ in pairs])
    X_dot = np.vstack([b for _, b in pairs])
    est = SEDS(args.K, verbose=1).fit(X, X_dot, starts=np.array([a[0] for a, _ in pairs]))
    est.model_.metadata.update({"skill": "catching", "state": "[x, x_dot], x = object - catcher", "units": "m, m/s",
                                "demonstrations": args.demos, "n_demos": len(demos)})
    est.save(args.out)
    print(json.dumps({"model": args.out, "result": est.result_.summary(), "certificate": est.certificate_.summary()},
                     indent=1, default=lambda o: np.asarray(o).tolist()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

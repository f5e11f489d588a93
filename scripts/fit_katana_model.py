"""Record the Katana catching demonstrations in the pybullet scene and fit the 3-D catching model.

Usage::

    python scripts/fit_katana_model.py [--demos FILE] [--out FILE] [--K 4] [--structure first_order|second_order]
                                       [--seed 0]

Demonstrations: the scripted teacher of ``seds_opt.sim.teacher`` moves the simulated Katana's TCP
(through the arm's own limit-respecting controller) to rendezvous with a ball rolling down the
10° ramp, for the release points, lateral offsets and initial speeds of
``seds_opt.sim.teacher.DEMO_RELEASES``; it records the executed TCP path and the ball's true
topmost point at 90 Hz. Model: SEDS (MSE, K = 4 as in the paper) on the 6-D relative state
``[x, x_dot]``, ``x = ball top - TCP``, with the samples near contact weighted up
(``1 + w exp(-|x| / 5 cm)``, ``--contact-weight w``, default 5) so the closing phase, which sets the
relative speed at contact, is fitted closely; every 4th sample (22.5 Hz). Measured variants (seed 0):
K = 4 with w = 5 catches in all three experiments (exp 2 before the reversal, again after it); every
5th sample or w = 3 missed rendezvous or caught late, w = 10 missed experiment 1, every 3rd sample
ended in IPOPT's restoration failure; the earlier K = 3 model caught exp 2 only after the reversal.
Deterministic (pybullet DIRECT is bit-reproducible). Prints JSON with the fit result and the
stability certificate.

``--structure second_order`` fits the kinematically consistent model (learned P), which the Katana
loop runs through its own acceleration; the packaged one is ``--structure second_order
--approach-rate 1.5 --out seds_opt/resources/katana_catching_3d_second_order.json --demos
seds_opt/resources/katana_demos_3d_second_order.npz``. Measured (2026-12-25, `seds-opt katana
--experiment all --model FILE --seeds 0 1 2`, noise, 20 ms latency): on the teacher's default
closing (1.0 /s), K = 4 / 5 / 6 / 8 with contact weight 3 / 5, no fit reached rendezvous in all 9
episodes (best 8 of 9: the model's last centimetres too slow for the episodes); with the
teacher closing at 1.5 /s or 2.0 /s every one of K = 4 / 5 / 6 with w = 3 / 5 did (12 fits, 9 of 9
each), and K = 4, w = 5 at 1.5 /s again at seeds 3-5 (9 of 9).
"""

from __future__ import annotations

import argparse

from seds_opt._io import check_distinct_paths
from seds_opt._json import dumps
from seds_opt.catching import save_demonstrations
from seds_opt.sim.teacher import DEMO_RELEASES, TeacherConfig, fit_catching_model, record_demonstrations


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # the shipped files are regenerated with --demos seds_opt/resources/katana_demos_3d.npz
    # --out seds_opt/resources/katana_catching_3d.json; by default nothing committed is touched
    p.add_argument("--demos", default="results/katana_demos_3d.npz", help="demonstrations file written (.npz)")
    p.add_argument("--out", default="results/katana_catching_3d.json", help="model file (.json)")
    p.add_argument("--K", type=int, default=4, help="number of Gaussian components")
    p.add_argument("--contact-weight", type=float, default=5.0, help="extra weight of the samples near contact")
    p.add_argument("--subsample", type=int, default=4, help="keep every n-th 90 Hz sample")
    p.add_argument("--structure", choices=["first_order", "second_order"], default="first_order",
                   help="second_order: the kinematically consistent model (learned P); default first_order")
    p.add_argument("--seed", type=int, default=0, help="k-means start of the fit (SEDS random_state)")
    p.add_argument("--approach-rate", type=float, default=TeacherConfig.approach_rate,
                   help="the teacher's closing rate in its last approach_distance [1/s] (default %(default)s; "
                        "the second-order model is fitted on demonstrations at 1.5)")
    p.add_argument("--hessian", choices=["exact", "exact-ad"], default="exact",
                   help="SEDS Hessian: exact (structured, default) or exact-ad (CasADi's AD graph, ~5x slower)")
    args = p.parse_args(argv)
    if args.contact_weight < 0 or args.subsample < 1:
        raise SystemExit("--contact-weight must be >= 0 and --subsample >= 1")
    if not args.approach_rate > 0:
        raise SystemExit(f"--approach-rate must be > 0, got {args.approach_rate}")
    if args.K < 1:
        raise SystemExit(f"--K must be >= 1, got {args.K}")
    check_distinct_paths({}, {"--demos": args.demos, "--out": args.out})
    teacher = TeacherConfig(approach_rate=args.approach_rate)
    demos = record_demonstrations(DEMO_RELEASES, config=teacher)
    save_demonstrations(args.demos, demos)
    est = fit_catching_model(demos, n_components=args.K, subsample=args.subsample, contact_weight=args.contact_weight,
                             hessian=args.hessian, verbose=1, structure=args.structure, random_state=args.seed)
    est.model_.metadata.update({
        "skill": "catching", "scene": "seds_opt.sim (Katana 6M180, 10 deg ramp)",
        "state": "[x, x_dot], x = ball top - TCP", "units": "m, m/s", "demonstrations": args.demos,
        "n_demos": len(demos), "teacher": {"approach_distance": teacher.approach_distance,
                                           "approach_rate": teacher.approach_rate, "max_accel": teacher.max_accel,
                                           "max_speed": teacher.max_speed, "end_distance": teacher.end_distance},
        "contact_weight": args.contact_weight, "subsample": args.subsample, "hessian": args.hessian,
        "structure": args.structure, "seed": args.seed,
    })
    est.save(args.out)
    print(dumps({"model": args.out, "demonstrations": args.demos, "n_demos": len(demos),
                      "durations_s": [float(d.t[-1]) for d in demos],
                      "result": est.result_.to_dict(), "certificate": est.certificate_.to_dict()},
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

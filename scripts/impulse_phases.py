"""Where a physical catch's impulse accrues: before both fingers hold the ball, and once both touch it.

    python scripts/impulse_phases.py --experiment 1 --seeds 0 1 2 [--controller learned|baseline] [--workers 2]

Runs each seed's physical episode as ``seds-opt katana --experiment E --physical`` does (noise, 20 ms
latency, the default gripper) and splits the hand's contact impulse over the catch window (first
contact to grasp, as ``catch_outcome`` counts it and splits it: ``ContactLog.impulse_by_fingers``)
into the physics steps in which fewer than both fingers touch the ball (one finger, or the palm) and
those in which both do. Prints one JSON object:
per seed the total and the two parts (N·s, each the norm of its summed impulse), the window's and the
one-finger phase's length (s), the time from the closure to the first contact (s), and the relative
speed at the first contact and at the grasp (m/s); a progress line per seed goes to stderr.
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from seds_opt._json import dumps
from seds_opt.model import load_model
from seds_opt.sim.camera import CameraConfig
from seds_opt.sim.experiments import EXPERIMENTS, ExperimentConfig, catch_outcome, default_model_path, run_episode
from seds_opt.sim.gripper import GripperConfig
from seds_opt.sim.teacher import demo_arm_config
from seds_opt.sim.world import CatchWorld


def phases(task) -> dict:
    """The impulse split of one ``(experiment, seed, controller)`` episode (see the module docstring)."""
    name, seed, controller = task
    cfg = ExperimentConfig(seed=seed, gripper=GripperConfig())
    arm_cfg = demo_arm_config()
    arm_cfg = replace(arm_cfg, latency_steps=int(math.ceil(cfg.latency / arm_cfg.control_period - 1e-9)))
    model = load_model(default_model_path()) if controller == "learned" else None
    with CatchWorld(arm_config=arm_cfg, camera_config=CameraConfig(seed=seed), gripper=cfg.gripper) as world:
        ep = run_episode(world, name, controller, cfg, model)
    out = catch_outcome(ep)
    row = {"seed": seed, "caught": out["caught"], "impulse": out["impulse"]}
    if out["first_contact_time"] is None:
        return row
    start = out["first_contact_time"]
    end = ep.grasped_at if ep.grasped_at is not None else float(ep.contact.t[-1])
    k = min(int(np.searchsorted(ep.t, end, side="right")) - 1, ep.t.size - 1)
    row.update(
        impulse_before_both=out["impulse_before_both_fingers"], impulse_both=out["impulse_both_fingers"],
        window=float(end - start), before_both=out["one_finger_time"],
        closure_to_first_contact=None if ep.closed_at is None else float(start - ep.closed_at),
        relative_speed_at_first_contact=out["relative_speed_at_first_contact"],
        relative_speed_at_grasp=float(np.linalg.norm(ep.ball_velocity[k] - ep.tcp_velocity[k])))
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiment", required=True, choices=EXPERIMENTS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--controller", choices=("learned", "baseline"), default="learned")
    parser.add_argument("--workers", type=int, default=1, help="processes (one episode each at a time)")
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    if any(s < 0 for s in args.seeds):
        parser.error("--seeds must be >= 0")
    tasks = [(args.experiment, s, args.controller) for s in args.seeds]
    rows = []
    pool = ProcessPoolExecutor(args.workers) if args.workers > 1 else None
    try:
        for i, row in enumerate((pool.map if pool else map)(phases, tasks), 1):
            print(f"impulse phases {i}/{len(tasks)} (seed {row['seed']})", file=sys.stderr, flush=True)
            rows.append(row)
    finally:
        if pool is not None:
            pool.shutdown()
    print(dumps({"experiment": args.experiment, "controller": args.controller, "seeds": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

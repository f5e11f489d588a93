"""Benchmark the simulated ball detection and tracking; prints a JSON report.

Moves the ping-pong ball along held (stick) and rolling paths in the pybullet scene, renders the
simulated CamBoard nano at 90 fps, and reports the detection error against the true topmost point,
the tracker's velocity error and the time per frame of rendering and of detection.

Usage::

    python scripts/bench_detection.py [--paths held_line roll_ramp ...] [--seed 0]
        [--position-method sphere|topmost] [--calibration-error-deg 0.5 --calibration-error-m 0.005]
        [--implementation compiled|numpy]

``--implementation`` selects the camera's, the detector's and the trackers' code (the compiled
kernels or their numpy references): the same frames, the same detections, a different time.
"""

from __future__ import annotations

import argparse
import json
import sys


def main(argv=None) -> int:
    from seds_opt.sim.benchmark import PATHS, run_detection_benchmark
    from seds_opt.sim.camera import CameraConfig
    from seds_opt.sim.detection import DetectorConfig, TrackerConfig

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", nargs="+", default=list(PATHS), choices=PATHS)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--position-method", default="sphere", choices=("sphere", "topmost"))
    parser.add_argument("--noise-std-at-1m", type=float, default=0.003)
    parser.add_argument("--dropout", type=float, default=0.01)
    parser.add_argument("--calibration-error-deg", type=float, default=0.0)
    parser.add_argument("--calibration-error-m", type=float, default=0.0)
    parser.add_argument("--implementation", default="compiled", choices=("compiled", "numpy"))
    args = parser.parse_args(argv)
    impl = args.implementation
    camera = CameraConfig(noise_std_at_1m=args.noise_std_at_1m, dropout_prob=args.dropout,
                          calibration_error_deg=args.calibration_error_deg,
                          calibration_error_m=args.calibration_error_m, implementation=impl)
    detector = DetectorConfig(noise_std_at_1m=args.noise_std_at_1m, position_method=args.position_method,
                              implementation=impl)
    trackers = {"ca": TrackerConfig(model="ca", implementation=impl),
                "cv": TrackerConfig(model="cv", process_noise=0.5, implementation=impl)}
    report = run_detection_benchmark(args.paths, camera_config=camera, detector_config=detector,
                                     tracker_configs=trackers, seed=args.seed)
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

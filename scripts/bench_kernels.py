"""The Katana loop's compiled kernels against their numpy references, timed in the same run.

    python scripts/bench_kernels.py [--repeats 2000] [--json results/bench_kernels.json]

On one scene (the default catching world: table, ramp, the ball on its stick beside the arm,
camera noise and dropout) each per-frame step runs with ``implementation="numpy"`` and with
``"compiled"`` on the same inputs, alternating blocks of calls: the detector's search in the window
around the ball, one full-frame search, the arm's control period (with its pybullet calls, and
pybullet's Jacobian on the numpy side), the learned field (one GMR evaluation), the learned
reference's step (RK4 and the field at its end), the frame's compositing with the static layer
(``getCameraImage`` itself excluded), the self-filter, and the loop's readout of the read-out window
(compositing, depth, noise and dropout, self-filter: the numpy camera's steps on the whole frame
against the compiled window passes).

Prints one JSON object: µs per call of each, and numpy / compiled. The kernels are loaded (or
compiled, the first time on a machine) before any timing.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from importlib.resources import files
from pathlib import Path

import numpy as np

from seds_opt import load_model
from seds_opt._io import write_text
from seds_opt._json import dumps
from seds_opt.gmm import gmr_single_state
from seds_opt.rollout import rk4_step
from seds_opt.sim import _compiled
from seds_opt.sim.camera import Camera, CameraConfig
from seds_opt.sim.detection import BallDetector, DetectorConfig
from seds_opt.sim.experiments import _FrameReadout, _self_filter
from seds_opt.sim.robot import ArmConfig, KatanaArm
from seds_opt.sim.world import CatchWorld


def _per_call(fns: dict, repeats: int) -> dict:
    """Median over 5 blocks of the µs per call of each of ``fns``, their blocks in turn (A B A B ...)."""
    blocks = {name: [] for name in fns}
    for _ in range(5):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(repeats):
                fn()
            blocks[name].append((time.perf_counter() - t0) / repeats * 1e6)
    return {name: float(np.median(b)) for name, b in blocks.items()}


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2000, help="calls per timed block (5 blocks each)")
    parser.add_argument("--json", type=Path, default=None, help="also write the result here")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    _compiled.warm_up()
    out = {"cpu": _cpu_name(), "n_cpus": os.cpu_count(), "repeats": args.repeats, "us_per_call": {}}
    with CatchWorld(camera_config=CameraConfig(seed=0)) as world:
        camera = world.camera
        world.scene.place_ball((0.0, 0.0, -5.0))  # out of view for the empty scene's background
        background = camera.capture_background(9)
        world.scene.hold_ball(np.array([0.5, -0.15, 0.1]))  # in view, clear of the arm
        buffer, seg = camera.render_buffer(segmentation=True)
        z = camera.true_depth(buffer)
        depth = camera.apply_sensor_model(z)
        detectors = {impl: BallDetector(camera.intrinsics, camera.T_robot_camera, background,
                                        DetectorConfig(implementation=impl)) for impl in ("numpy", "compiled")}
        first = detectors["numpy"].detect(depth)
        if first is None:
            print("the ball was not detected in the benchmark's frame", file=sys.stderr)
            return 1
        window = detectors["numpy"]._window(None)[:4]
        H, W = depth.shape
        steps = {
            "detection, window search": {impl: (lambda d=d: d._search(depth, *window))
                                         for impl, d in detectors.items()},
            "detection, full-frame search": {impl: (lambda d=d: d._search(depth, 0, H, 0, W))
                                             for impl, d in detectors.items()},
        }
        arms = {impl: KatanaArm(world.client, config=ArmConfig(implementation=impl, latency_steps=2))
                for impl in ("numpy", "compiled")}
        target = arms["numpy"].tcp_position() + np.array([0.02, -0.01, 0.01])
        v = np.array([0.05, 0.02, -0.01])
        steps["arm, one control period"] = {impl: (lambda a=a: a.command(v, target)) for impl, a in arms.items()}
        model = load_model(files("seds_opt") / "resources" / "katana_catching_3d.json")
        xi = np.array([0.1, -0.05, 0.02, -0.1, 0.05, 0.0])
        fields = {"numpy": gmr_single_state(model.terms), "compiled": _compiled.gmr_field(model.terms)}
        steps["learned field, one state"] = {impl: (lambda f=f: f(xi)) for impl, f in fields.items()}
        h, plain = 1.0 / 90.0, fields["numpy"]
        k1 = plain(xi)
        steps["learned reference, one RK4 step and the field at its end"] = {
            "numpy": lambda: plain(rk4_step(plain, xi, h, k1=k1)),
            "compiled": lambda: fields["compiled"].rk4_step(xi, h, k1)}
        static_buffer, static_seg = camera._static  # the world's frozen table and ramp
        # (numpy's two where as Camera.render_buffer does them; the compiled pass overwrites the frame
        # pybullet returned, so here it is timed on copies, their cost included)
        steps["compositing with the static layer"] = {
            "numpy": lambda: (np.where(buffer < static_buffer, buffer, static_buffer),
                              np.where(buffer < static_buffer, seg, static_seg)),
            "compiled": lambda: _compiled.composite(buffer.copy(), seg.copy(), static_buffer, static_seg)}
        arm_id = arms["numpy"].body_id
        filters = {impl: _self_filter(True, impl == "compiled") for impl in ("numpy", "compiled")}
        steps["self-filter"] = {impl: (lambda f=f: f(depth, seg, arm_id)) for impl, f in filters.items()}
        raw_frame = camera.render_buffer(segmentation=True, composite=False)
        numpy_camera = Camera(world.client, CameraConfig(seed=0, implementation="numpy"))
        numpy_camera._static = camera._static  # the same frozen table and ramp (freezing hides them from renders)
        readouts = {"numpy": _FrameReadout(numpy_camera, arm_id), "compiled": _FrameReadout(camera, arm_id)}
        read_window = detectors["numpy"]._widened(detectors["numpy"]._window(None))
        steps["readout of the read-out window"] = {  # (on copies of the frame: compositing writes into it)
            impl: (lambda r=r: r.read(raw_frame[0].copy(), raw_frame[1].copy(), read_window))
            for impl, r in readouts.items()}
        for name, impls in steps.items():
            times = _per_call(impls, args.repeats)
            times["numpy / compiled"] = times["numpy"] / times["compiled"]
            out["us_per_call"][name] = times
            print(f"{name}: " + ", ".join(f"{k} {v:.2f}" for k, v in times.items()), file=sys.stderr, flush=True)
    text = dumps(out)
    print(text)
    if args.json is not None:
        write_text(args.json, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Command line interface ``seds-opt``: parses arguments, calls the library, prints JSON."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _emit(data, json_path):
    text = json.dumps(data, indent=1, default=_json_default)
    if json_path in (None, "-"):
        print(text)
    else:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(text + "\n")
        print(f"wrote {json_path}", file=sys.stderr)


def _components(value: str):
    if value == "auto":
        return "auto"
    try:
        k = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--K must be a positive integer or 'auto', got {value!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"--K must be >= 1, got {k}")
    return k


def _shapes(values):
    from .data.lasa import LASA_SHAPES, LASA_SINGLE_PATTERN_SHAPES

    if not values:
        return LASA_SINGLE_PATTERN_SHAPES
    unknown = [v for v in values if v not in LASA_SHAPES]
    if unknown:
        raise SystemExit(f"seds-opt: unknown LASA shape(s) {unknown}; valid: {', '.join(LASA_SHAPES)}")
    return tuple(values)


def cmd_bench_lasa(args) -> int:
    from .analysis.lasa_bench import LasaBenchConfig, run_lasa_benchmark

    if args.repeats < 1:
        raise SystemExit(f"seds-opt: --repeats must be >= 1, got {args.repeats}")
    cfg = LasaBenchConfig(shapes=_shapes(args.shapes), objective=args.objective, n_components=args.K,
                          random_state=args.seed, repeats=args.repeats, figures=not args.no_figures,
                          peer=not args.no_peer)
    report = run_lasa_benchmark(cfg, out_dir=args.out, progress=not args.quiet)
    print((Path(args.out) / "lasa_benchmark.md").read_text(), file=sys.stderr)
    if args.json:
        _emit(report, args.json)
    return 0


def cmd_bench_gmr(args) -> int:
    from .analysis.speed import bench_gmr_evaluation

    _emit(bench_gmr_evaluation(n_states=args.n, shape=args.shape, n_components=args.K, repeats=args.repeats),
          args.json)
    return 0


def cmd_bench_fit(args) -> int:
    from .analysis.speed import bench_fit_speed

    _emit(bench_fit_speed(shapes=_shapes(args.shapes), n_components=args.K, repeats=args.repeats), args.json)
    return 0


def cmd_bench_catch(args) -> int:
    from .catching.grid import default_catching_model, run_scenario_grid
    from .catching.simulation import CatcherConfig

    model = _load_any_model(args.model) if args.model else default_catching_model()
    cfg = CatcherConfig(noise_position=args.noise_position, noise_velocity=args.noise_velocity, latency=args.latency)
    _emit(run_scenario_grid(model, cfg, seed=args.seed), args.json)
    return 0


def cmd_fit(args) -> int:
    from .data.demos import SavitzkyGolay, preprocess_demonstrations
    from .data.files import load_position_demonstrations
    from .data.lasa import lasa_demonstrations
    from .seds import SEDS

    if (args.lasa is None) == (args.demos is None):
        raise SystemExit("seds-opt: give exactly one of --lasa NAME and --demos FILE")
    if args.lasa is not None:
        demos = lasa_demonstrations(args.lasa, list(range(7)) if args.all_demos else [0, 1, 2, 3],
                                    subsample=args.subsample)
    else:
        positions, times = load_position_demonstrations(args.demos)
        smoothing = SavitzkyGolay(args.smooth, 3) if args.smooth else None
        demos = preprocess_demonstrations(positions, times=times, smoothing=smoothing,
                                          velocity_method="savgol" if smoothing else "central",
                                          trim_speed=args.trim_speed, subsample=args.subsample,
                                          shift_each=args.shift_each)
    # fit in the data's own frame: the model's attractor is where the demonstrations end
    est = SEDS(args.K, objective=args.objective, attractor=demos.attractor, verbose=2 if args.verbose else 1,
               random_state=args.seed)
    est.fit(demos.X + demos.attractor, demos.X_dot, starts=demos.starts + demos.attractor,
            groups=np.repeat(np.arange(demos.n_demos), demos.lengths))
    est.model_.metadata.update({"lasa_shape": args.lasa, "units": "mm, mm/s"} if args.lasa else
                               {"demonstrations": str(args.demos)})
    path = est.save(args.out)
    if args.mat:
        est.model_.export_mat(args.mat)
    _emit({"model": str(path), "result": est.result_.summary(), "certificate": est.certificate_.summary()},
          args.json)
    return 0


def _load_any_model(path: str, attractor=None):
    from .model import DSModel, load_model

    if not Path(path).exists():
        raise SystemExit(f"seds-opt: model file {path!r} does not exist")
    if path.lower().endswith(".mat"):
        return DSModel.from_mat(path, attractor=attractor)
    return load_model(path)


def _floats(value: str):
    try:
        return [float(v) for v in value.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {value!r}") from None


def cmd_analyze(args) -> int:
    from .analysis.stability import analyze_model, write_report

    model = _load_any_model(args.model, args.attractor)
    report = analyze_model(model, margin=args.margin, n_samples=args.samples, n_rollouts=args.rollouts)
    summary = report.summary()
    if args.report:
        summary["report"] = str(write_report(report, model, args.report, title=Path(args.model).stem))
    if args.json:
        _emit(summary, args.json)
    else:
        print(f"{args.model}: {'stable' if report.stable else 'NOT certified stable'}"
              + ("" if report.stable else ": " + "; ".join(report.reasons)))
    return 0 if report.stable else 3


def cmd_reproduce(args) -> int:
    from .analysis.lasa_bench import LasaBenchConfig, run_lasa_benchmark
    from .analysis.speed import bench_gmr_evaluation

    out = Path(args.out)
    cfg = LasaBenchConfig(shapes=_shapes(args.shapes), objective="mse", n_components=args.K)
    report = run_lasa_benchmark(cfg, out_dir=out / "lasa", progress=True)
    speed = bench_gmr_evaluation()
    (out / "gmr_speed.json").write_text(json.dumps(speed, indent=1, default=_json_default))
    from .analysis.stability import analyze_models
    from .model import load_model

    model_dir = out / "lasa" / "models"
    stability = analyze_models({p.stem: load_model(p) for p in sorted(model_dir.glob("*.json"))}, out / "stability")
    print((out / "lasa" / "lasa_benchmark.md").read_text())
    print((out / "stability" / "summary.md").read_text())
    print(json.dumps({"lasa_summary": report["summary"], "gmr_evaluation": speed,
                      "stability": {"models": len(stability), "stable": sum(s["stable"] for s in stability)}},
                     indent=1, default=_json_default))
    print(f"results written under {out}/", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="seds-opt", description="SEDS in CasADi/IPOPT: learn stable dynamical systems "
                                "from demonstrations and benchmark them.")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("reproduce", help="the main job: fit and benchmark the LASA shapes, analyse the stability "
                       "of every model, write figures and tables")
    r.add_argument("--out", default="results", help="output folder (default: results/)")
    r.add_argument("--shapes", nargs="*", help="LASA shapes (default: the 26 single-pattern shapes)")
    r.add_argument("--K", type=_components, default=6, help="components per model, or 'auto' (BIC)")
    r.set_defaults(func=cmd_reproduce)

    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="bench", required=True)
    bl = bsub.add_parser("lasa", help="LASA benchmark (LPV-DS protocol) against the gmr peer")
    bl.add_argument("--shapes", nargs="*", help="LASA shapes (default: 26 single-pattern shapes)")
    bl.add_argument("--objective", choices=["mse", "likelihood"], default="mse")
    bl.add_argument("--K", type=_components, default=6,
                    help="components, or 'auto' (held-out-demo validation, K <= 10)")
    bl.add_argument("--seed", type=int, default=0, help="seed of the first repetition")
    bl.add_argument("--repeats", type=int, default=1, help="repetitions per shape with seeds seed, seed+1, ...")
    bl.add_argument("--json", help="write the full report as JSON to this file ('-' for stdout)")
    bl.add_argument("--out", default="analysis/lasa", help="folder of the markdown table and figures")
    bl.add_argument("--no-figures", action="store_true")
    bl.add_argument("--no-peer", action="store_true", help="skip the gmr peer")
    bl.add_argument("--quiet", action="store_true")
    bl.set_defaults(func=cmd_bench_lasa)
    bg = bsub.add_parser("gmr", help="GMR evaluation speed against gmr.GMM.predict")
    bg.add_argument("--n", type=int, default=10_000, help="number of states")
    bg.add_argument("--shape", default="Angle")
    bg.add_argument("--K", type=int, default=6)
    bg.add_argument("--repeats", type=int, default=20)
    bg.add_argument("--json", default="-")
    bg.set_defaults(func=cmd_bench_gmr)
    bf = bsub.add_parser("fit", help="fit time of SEDS against gmr's EM on the same data")
    bf.add_argument("--shapes", nargs="*", help="LASA shapes")
    bf.add_argument("--K", type=int, default=6)
    bf.add_argument("--repeats", type=int, default=1)
    bf.add_argument("--json", default="-")
    bf.set_defaults(func=cmd_bench_fit)

    a = sub.add_parser("analyze", help="stability analysis of a model (JSON or original-toolbox .mat); "
                       "exit code 3 when it is not certified stable")
    a.add_argument("model", help="model file: seds_opt JSON, or .mat with Priors, Mu, Sigma")
    a.add_argument("--report", help="folder for the markdown report and figures")
    a.add_argument("--json", help="write the summary as JSON to this file ('-' for stdout)")
    a.add_argument("--margin", type=float, default=0.0, help="required margin of the SEDS condition")
    a.add_argument("--samples", type=int, default=40_000, help="V_dot samples in the region")
    a.add_argument("--rollouts", type=int, default=100, help="rollout starts on the grid")
    a.add_argument("--attractor", type=_floats, help=".mat only: the target, e.g. 0,0 (default: xT or origin)")
    a.set_defaults(func=cmd_analyze)

    bc = bsub.add_parser("catch", help="grid of catching scenarios: learned catcher vs position-only baseline")
    bc.add_argument("--model", help="relative-state model (default: the shipped 2-D catching model)")
    bc.add_argument("--noise-position", type=float, default=0.002, help="std of position measurements [m]")
    bc.add_argument("--noise-velocity", type=float, default=0.01, help="std of velocity measurements [m/s]")
    bc.add_argument("--latency", type=float, default=0.02, help="measurement latency [s]")
    bc.add_argument("--seed", type=int, default=0)
    bc.add_argument("--json", default="-")
    bc.set_defaults(func=cmd_bench_catch)

    f = sub.add_parser("fit", help="fit SEDS to a LASA shape or recorded demonstrations and save the model")
    f.add_argument("--lasa", help="LASA shape name")
    f.add_argument("--demos", help="recorded demonstrations: .npz (pos_i, t_i) or .csv (demo,t,x_0,...)")
    f.add_argument("--smooth", type=int, help="--demos: Savitzky-Golay window (odd) for positions and velocities")
    f.add_argument("--trim-speed", type=float, help="--demos: trim quiet start/end below this speed")
    f.add_argument("--shift-each", action="store_true",
                   help="--demos: shift each demo by its own end point (as the original toolbox does)")
    f.add_argument("--K", type=_components, default=6)
    f.add_argument("--objective", choices=["mse", "likelihood"], default="mse")
    f.add_argument("--subsample", type=int, default=2)
    f.add_argument("--all-demos", action="store_true", help="train on all 7 demos (default: 1-4)")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--out", required=True, help="model file (.json)")
    f.add_argument("--mat", help="also export the original toolbox layout to this .mat file")
    f.add_argument("--json", default="-")
    f.add_argument("--verbose", action="store_true", help="print IPOPT's iteration log")
    f.set_defaults(func=cmd_fit)
    return p


def main(argv=None) -> int:
    """Entry point of the ``seds-opt`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, OSError, RuntimeError) as exc:
        # bad input (the library's typed errors subclass these builtins), unreadable files, failed
        # solves: one clear line, exit code 1, no traceback
        print(f"seds-opt: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())

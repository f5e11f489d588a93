"""Probe the command line's promises about files and interrupts, on this checkout or another one.

Usage::

    python scripts/probe_files.py [--code DIR] [--out results/probe_files]

Each case runs ``python -m seds_opt.cli`` from the package in ``--code`` (default: the installed
one; give an older checkout to measure "before") in a scratch folder under ``--out`` and records
the exit code, the last line on stderr, the time, and whether an input file changed. Also: two
processes saving different models to one path while a reader polls it (40 trials), and SIGINT /
SIGTERM in the coarse IPOPT stage of a real fit and 3-4 s into other long commands. Writes
``probe.json`` and ``probe.md`` to ``--out``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from seds_opt._io import write_text  # this process writes with the installed package; the probed runs use --code
from seds_opt._json import dumps

SAVER = ("import sys\nfrom seds_opt.catching.grid import default_catching_model\n"
         "m = default_catching_model(int(sys.argv[2]))\nfor _ in range(int(sys.argv[3])):\n    m.save(sys.argv[1])\n")
READER = ("import sys\nfrom seds_opt import load_model\nok = bad = 0\nimport os\n"
          "while not os.path.exists(sys.argv[2]):\n    try:\n        load_model(sys.argv[1]); ok += 1\n"
          "    except Exception:\n        bad += 1\nprint(ok, bad)\n")


def digest(path) -> str | None:
    path = Path(path)
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines()
             if ln.strip() and not ln.startswith("[") and "pybullet build time" not in ln]
    return lines[-1][:150] if lines else ""


class Probe:
    def __init__(self, code: str | None, work: Path):
        self.env = {**os.environ, "MPLBACKEND": "Agg"}
        if code:
            self.env["PYTHONPATH"] = str(Path(code).resolve())
        self.cli = [sys.executable, "-m", "seds_opt.cli"]
        self.work = work
        self.rows: list[dict] = []

    def run(self, case: str, args: list[str], watched=(), timeout: float = 60, prefix: str = "") -> dict:
        before = {f: digest(self.work / f) for f in watched}
        cmd = self.cli + args
        if prefix:  # a shell prefix such as a memory limit
            cmd = ["bash", "-c", prefix + " exec " + " ".join(map(str, cmd))]
        t0 = time.perf_counter()
        try:
            done = subprocess.run(cmd, cwd=self.work, capture_output=True, text=True, timeout=timeout, env=self.env)
            code, err = done.returncode, done.stderr
        except subprocess.TimeoutExpired:
            code, err = f"still running after {timeout:.0f} s", ""
        row = {"case": case, "exit": code, "seconds": round(time.perf_counter() - t0, 2), "stderr": last_line(err),
               "changed": [f for f in watched if digest(self.work / f) != before[f]]}
        self.rows.append(row)
        print(dumps(row), file=sys.stderr, flush=True)
        return row

    def interrupt(self, case: str, args: list[str], sig, *, marker: str | None = None, delay: float = 3.0):
        """Send ``sig`` ``delay`` s after ``marker`` appears in the output (or after the start)."""
        scratch = self.work / f"int_{len(self.rows)}"
        scratch.mkdir()
        proc = subprocess.Popen(self.cli + args, cwd=scratch, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, env={**self.env, "PYTHONUNBUFFERED": "1"},
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        if marker is not None:
            for line in proc.stdout:
                if marker in line:
                    break
        time.sleep(delay)
        t0 = time.perf_counter()
        proc.send_signal(sig)
        try:
            out, _ = proc.communicate(timeout=60)
            code = proc.returncode
        except subprocess.TimeoutExpired:
            proc.kill()
            out, code = proc.communicate()[0], "still running 60 s after the signal"
        row = {"case": case, "exit": code, "seconds": round(time.perf_counter() - t0, 2), "stderr": last_line(out),
               "changed": sorted(str(p.relative_to(scratch)) for p in scratch.rglob("*") if p.is_file())}
        self.rows.append(row)
        print(dumps(row), file=sys.stderr, flush=True)

    def concurrent_saves(self, trials: int = 40, saves: int = 40) -> None:
        failed = reads = corrupt = 0
        for trial in range(trials):
            path, stop = self.work / f"shared{trial}.json", self.work / f"stop{trial}"
            subprocess.run([sys.executable, "-c", SAVER, str(path), "2", "1"], env=self.env, check=True)
            reader = subprocess.Popen([sys.executable, "-c", READER, str(path), str(stop)], env=self.env,
                                      stdout=subprocess.PIPE, text=True)
            writers = [subprocess.Popen([sys.executable, "-c", SAVER, str(path), str(d), str(saves)], env=self.env)
                       for d in (2, 3)]
            for w in writers:
                w.wait()
            stop.touch()
            ok, bad = map(int, reader.communicate()[0].split())
            reads, failed = reads + ok + bad, failed + bad
            load = f"from seds_opt import load_model; load_model({str(path)!r})"
            check = subprocess.run([sys.executable, "-c", load], env=self.env, capture_output=True)
            corrupt += check.returncode != 0
        row = {"case": f"two processes x {saves} saves to one path, a reader polling ({trials} trials)",
               "exit": "", "seconds": "", "stderr": f"{failed} of {reads} reads failed (empty or partial file); "
               f"{corrupt} of {trials} files corrupt at the end", "changed": []}
        self.rows.append(row)
        print(dumps(row), file=sys.stderr, flush=True)


def make_inputs(probe: Probe) -> None:
    w = probe.work
    t = np.linspace(0, 6, 120)
    demos = [np.column_stack([s, 0.5 * s]) * (np.exp(-t) - np.exp(-t[-1]))[:, None] for s in (1.0, -2.0, 3.0)]
    rows = np.vstack([np.column_stack([np.full(t.size, i), t, p]) for i, p in enumerate(demos)])
    np.savetxt(w / "d.csv", rows, delimiter=",", header="demo,t,x_0,x_1", comments="")
    np.savez(w / "d.npz", **{f"pos_{i}": p for i, p in enumerate(demos)}, **{f"t_{i}": t for i in range(3)})
    subprocess.run(probe.cli + ["fit", "--lasa", "Line", "--K", "2", "--out", "base.json", "--mat", "base.mat",
                                "--json", "base_summary.json"], cwd=w, env=probe.env, capture_output=True, check=True)
    os.symlink("/dev/zero", w / "zero.json")
    os.mkfifo(w / "fifo.json")
    (w / "folder").mkdir()
    (w / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    # a correctly shaped model of about 50 MB: K = 64 components of a 2d = 140-dimensional joint GMM
    rng = np.random.default_rng(0)
    d, K = 70, 64
    root = np.eye(2 * d) + 0.01 * rng.normal(size=(K, 2 * d, 2 * d))
    big = {"format": "seds_opt.model", "format_version": 1, "n_dims": d, "n_components": K, "attractor": [0.0] * d,
           "priors": [1.0 / K] * K, "means": rng.normal(size=(K, 2 * d)).tolist(),
           "covariances": (root @ np.transpose(root, (0, 2, 1))).tolist(), "metadata": {}}
    (w / "big.json").write_text(dumps(big, indent=1))
    from scipy.io import loadmat, savemat

    raw = loadmat(w / "base.mat")
    savemat(w / "p7.mat", {"Priors": 7 * raw["Priors"], "Mu": raw["Mu"], "Sigma": raw["Sigma"], "xT": raw["xT"]})
    (w / "clone" / "analysis" / "lasa").mkdir(parents=True)
    (w / "clone" / "analysis" / "lasa" / "lasa_benchmark.md").write_text("the committed table\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--code", help="folder holding the seds_opt package to probe (default: the installed one)")
    p.add_argument("--out", default="results/probe_files")
    args = p.parse_args(argv)
    out = Path(args.out)
    work = out / "work"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    probe = Probe(args.code, work.resolve())
    make_inputs(probe)

    def fresh_model():
        shutil.copy(work / "base.json", work / "m.json")

    probe.run("fit --demos d.csv --out d.csv", ["fit", "--demos", "d.csv", "--out", "d.csv"], ["d.csv"])
    fresh_model()
    probe.run("fit --lasa Angle --out m.json --json m.json",
              ["fit", "--lasa", "Angle", "--out", "m.json", "--json", "m.json"], ["m.json"])
    fresh_model()
    probe.run("fit --lasa Angle --out m.json --mat m.json",
              ["fit", "--lasa", "Angle", "--out", "m.json", "--mat", "m.json"], ["m.json"])
    fresh_model()
    probe.run("analyze m.json --json m.json", ["analyze", "m.json", "--json", "m.json"], ["m.json"])
    probe.run("fit --demos d.npz --out x.json --mat d.npz",
              ["fit", "--demos", "d.npz", "--out", "x.json", "--mat", "d.npz"], ["d.npz"])
    probe.concurrent_saves()
    probe.interrupt("SIGINT in the coarse IPOPT stage of fit --lasa GShape (0.1 s after its start)",
                    ["fit", "--lasa", "GShape", "--out", "m.json", "--json", "s.json"], signal.SIGINT,
                    marker="gains-only stage", delay=0.1)
    probe.interrupt("SIGTERM in the coarse IPOPT stage of fit --lasa GShape",
                    ["fit", "--lasa", "GShape", "--out", "m.json", "--json", "s.json"], signal.SIGTERM,
                    marker="gains-only stage", delay=0.1)
    for label, cmd in (("katana --experiment 1 --out kat", ["katana", "--experiment", "1", "--out", "kat"]),
                       ("timing-report --out tim", ["timing-report", "--out", "tim"]),
                       ("bench lasa --shapes Line Angle GShape --no-peer --out bl",
                        ["bench", "lasa", "--shapes", "Line", "Angle", "GShape", "--no-peer", "--no-figures",
                         "--quiet", "--out", "bl"])):
        probe.interrupt(f"SIGINT 3 s into {label}", cmd, signal.SIGINT, delay=3.0)
    probe.run("analyze zero.json (a link to /dev/zero; 4 GB address-space limit)", ["analyze", "zero.json"],
              timeout=60, prefix="ulimit -v 4000000;")
    probe.run("analyze fifo.json (a FIFO without writer)", ["analyze", "fifo.json"], timeout=10)
    size = (work / "big.json").stat().st_size / 2**20
    probe.run(f"analyze big.json (a correctly shaped {size:.0f} MB model, K = 64, d = 70)", ["analyze", "big.json"],
              timeout=60)
    probe.run("analyze deep.json (100 000 nested lists)", ["analyze", "deep.json"])
    probe.run("analyze folder", ["analyze", "folder"])
    probe.run("analyze p7.mat (.mat priors summing to 7)", ["analyze", "p7.mat"])
    probe.run("fit --demos d.csv --smooth 0", ["fit", "--demos", "d.csv", "--smooth", "0", "--out", "s0.json"])
    probe.run("catch --object-start 1e308,1e308", ["catch", "--object-start", "1e308,1e308"])
    probe.run("catch --object-velocity -0.2,0.1", ["catch", "--object-velocity", "-0.2,0.1", "--t-max", "2"])
    probe.run("fit --lasa Line --K zero", ["fit", "--lasa", "Line", "--K", "zero", "--out", "z.json"])
    probe.run("--version", ["--version"])
    probe.work = work.resolve() / "clone"
    probe.run("bench lasa --shapes Line, in a clone", ["bench", "lasa", "--shapes", "Line", "--K", "2", "--no-peer",
                                                       "--no-figures", "--quiet"], ["analysis/lasa/lasa_benchmark.md"])
    lines = ["# Files and interrupts: probe of the command line", "",
             f"`python scripts/probe_files.py{' --code ' + args.code if args.code else ''} --out {args.out}`", "",
             "| input | exit | s | last line on stderr | files changed / written |", "|---|---|---|---|---|"]
    for r in probe.rows:
        lines.append(f"| `{r['case']}` | {r['exit']} | {r['seconds']} | {r['stderr'].replace('|', '/')} | "
                     f"{', '.join(r['changed']) or '—'} |")
    write_text(out / "probe.md", "\n".join(lines) + "\n")
    write_text(out / "probe.json", dumps(probe.rows, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

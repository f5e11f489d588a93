"""Compare two result folders (e.g. two ``seds-opt reproduce`` runs) JSON file by JSON file.

Usage::

    python scripts/compare_results.py BEFORE_DIR AFTER_DIR [--rtol 0] [--json FILE]

Every ``*.json`` under BEFORE_DIR is matched with the same relative path under AFTER_DIR and walked
value by value. Wall-clock figures (keys such as ``fit_time``, ``*_ms``, ``realtime_factor``,
``wall_s``) differ from run to run and are listed separately, not counted as differences; strings
that name either folder are compared with the folder replaced. Prints one JSON summary: files
compared, files only on one side, and every differing value with its path, both values and the
relative difference.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

# keys whose values are measured wall-clock or CPU times (or derived from them), never reproducible
TIMING_KEY = re.compile(r"(fit|solve|build|init|predict|eval|wall|cpu|run|total|ipopt|outside)_time|"
                        r"(^|_)(ms|s|seconds|elapsed|speedup|fps)$|_ms_|realtime|time_share|where_s|per_frame|"
                        r"per_prediction|_seconds|speedup_|ratio_to_fastest|^fastest$|meets_requirement")


def _is_timing(key: str) -> bool:
    return bool(TIMING_KEY.search(key.lower()))


def _walk(a, b, path: str, roots, out: dict, rtol: float, timing: bool = False):
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            sub = f"{path}.{key}" if path else str(key)
            if key not in a or key not in b:
                out["differences"].append({"path": sub, "before": a.get(key, "<missing>"),
                                           "after": b.get(key, "<missing>")})
                continue
            _walk(a[key], b[key], sub, roots, out, rtol, timing or _is_timing(str(key)))
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out["differences"].append({"path": path, "before": f"list of {len(a)}", "after": f"list of {len(b)}"})
            return
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _walk(x, y, f"{path}[{i}]", roots, out, rtol, timing)
        return
    if isinstance(a, str) and isinstance(b, str):
        a, b = a.replace(roots[0], "<root>"), b.replace(roots[1], "<root>")
    equal = a == b
    if not equal and isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool):
        if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
            equal = True
        else:
            scale = max(abs(a), abs(b))
            equal = abs(a - b) <= rtol * scale
    if equal:
        return
    entry = {"path": path, "before": a, "after": b}
    if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool):
        scale = max(abs(a), abs(b))
        entry["relative"] = abs(a - b) / scale if scale else 0.0
    out["timing_differences" if timing else "differences"].append(entry)


def compare(before: Path, after: Path, rtol: float = 0.0) -> dict:
    """The comparison of every JSON file under ``before`` with its twin under ``after``."""
    out = {"before": str(before), "after": str(after), "rtol": rtol, "files": [], "only_before": [],
           "only_after": [], "unreadable": [], "differences": [], "timing_differences": []}
    names_a = {p.relative_to(before) for p in before.rglob("*.json")}
    names_b = {p.relative_to(after) for p in after.rglob("*.json")}
    out["only_before"] = sorted(map(str, names_a - names_b))
    out["only_after"] = sorted(map(str, names_b - names_a))
    roots = (str(before), str(after))
    for name in sorted(names_a & names_b):
        try:
            a = json.loads((before / name).read_text())
            b = json.loads((after / name).read_text())
        except (OSError, ValueError) as exc:
            out["unreadable"].append({"file": str(name), "error": str(exc)})
            continue
        out["files"].append(str(name))
        _walk(a, b, str(name), roots, out, rtol)
    out["n_differences"] = len(out["differences"])
    out["n_timing_differences"] = len(out["timing_differences"])
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--rtol", type=float, default=0.0, help="relative tolerance on numbers (default 0: exact)")
    p.add_argument("--json", help="also write the summary to this file")
    args = p.parse_args(argv)
    for name in ("before", "after"):
        if not getattr(args, name).is_dir():
            print(f"error: {name} folder {getattr(args, name)} does not exist", file=sys.stderr)
            return 2
    if not args.rtol >= 0:
        print(f"error: --rtol must be >= 0, got {args.rtol}", file=sys.stderr)
        return 2
    result = compare(args.before, args.after, args.rtol)
    text = json.dumps(result, indent=1, default=str)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print(text)
    return 0 if not result["differences"] and not result["only_before"] and not result["only_after"] else 1


if __name__ == "__main__":
    raise SystemExit(main())

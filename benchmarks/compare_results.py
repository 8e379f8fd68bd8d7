"""Compare the figures of two runs (results.json / certificate.json), number by number.

    python benchmarks/compare_results.py OLD_DIR NEW_DIR [--rtol 1e-9] [--atol 1e-12]

Each directory holds one sub-folder per problem (as written by ``studio run --out DIR/NAME`` and
``studio certify --out DIR/NAME``). Every number present in both files at the same JSON path is compared
with ``|a - b| <= atol + rtol |b|``; keys present in only one file are listed (a changed schema), and
timings, versions, paths and digests are ignored (they differ by construction). Prints one line per
problem and file, and the worst differences; exit code 1 if a number differs beyond the tolerance.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

IGNORED = ("timing", "time", "versions", "provenance", "digest", "problem_file", "file", "record", "compile_time",
           "solve_time", "total_time", "total", "solver", "statuses", "status", "message", "history", "rate_search",
           "gamma_search", "refinement", "report_figures", "figures", "problem_sha256", "problem_hash", "files")


def _walk(a, b, path, out):
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k in IGNORED:
                continue
            if k not in a or k not in b:
                out["schema"].append(f"{path}/{k}: only in {'new' if k in b else 'old'}")
                continue
            _walk(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out["schema"].append(f"{path}: length {len(a)} -> {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            _walk(x, y, f"{path}[{i}]", out)
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        fa, fb = float(a), float(b)
        if math.isnan(fa) and math.isnan(fb):
            return
        d = abs(fa - fb)
        rel = d / max(abs(fb), 1e-300)
        out["numbers"].append((path, fa, fb, d, rel))
    elif a is None and isinstance(b, (int, float)) or b is None and isinstance(a, (int, float)):
        out["numbers"].append((path, a, b, math.inf, math.inf))
    elif a != b and not (isinstance(a, str) and isinstance(b, str)):
        out["schema"].append(f"{path}: {str(a)[:40]} -> {str(b)[:40]}")


def compare(old: Path, new: Path, *, rtol: float, atol: float) -> int:
    bad = 0
    for sub in sorted(p for p in old.iterdir() if p.is_dir()):
        for name in ("results.json", "certificate.json"):
            fa, fb = sub / name, new / sub.name / name
            if not fa.is_file():
                continue
            if not fb.is_file():
                print(f"{sub.name}/{name}: missing in {new}")
                bad += 1
                continue
            out = {"numbers": [], "schema": []}
            _walk(json.loads(fa.read_text()), json.loads(fb.read_text()), "", out)
            nums = out["numbers"]
            off = [n for n in nums if not n[3] <= atol + rtol * abs(n[2] if n[2] is not None else 0.0)]
            worst = max(nums, key=lambda n: n[4] if n[3] > atol else 0.0, default=None)
            w = f"; worst relative {worst[4]:.2e} at {worst[0]}" if worst is not None and worst[3] > atol else ""
            print(f"{sub.name}/{name}: {len(nums)} numbers, {len(off)} beyond rtol {rtol:g} / atol {atol:g}{w}; "
                  f"{len(out['schema'])} schema differences")
            for n in sorted(off, key=lambda n: -n[4])[:8]:
                print(f"    {n[0]}: {n[1]} -> {n[2]} (rel {n[4]:.2e})")
            for s in out["schema"][:8]:
                print(f"    schema: {s}")
            bad += bool(off)
    return 1 if bad else 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-9)
    ap.add_argument("--atol", type=float, default=1e-12)
    args = ap.parse_args(argv)
    return compare(args.old, args.new, rtol=args.rtol, atol=args.atol)


if __name__ == "__main__":
    sys.exit(main())

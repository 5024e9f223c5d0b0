"""Evaluation success of several points (a sweep's, one task set), per task: its mean over the points in
windows of env steps, the largest single evaluation, and how many evaluations were nonzero.

    python experiments/repro/evalstats.py DIR/skills/<name>/points/{0..11} [--window 1000000]

Reads each point's eval.jsonl (`{"env_steps", "success": [per task]}` rows).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

from skill_mjx.metrics import read_jsonl


def stats(rows_by_point: list[list[dict]], window: int) -> list[dict]:
    """Per task: {"window_means": {window start: mean success}, "max": (value, point, env steps),
    "nonzero": n, "evaluations": n}."""
    tasks = len(rows_by_point[0][0]["success"])
    out = []
    for t in range(tasks):
        by_window, best, nonzero, total = defaultdict(list), (0.0, None, None), 0, 0
        for i, rows in enumerate(rows_by_point):
            for r in rows:
                s = r["success"][t]
                by_window[r["env_steps"] // window * window].append(s)
                nonzero, total = nonzero + (s > 0), total + 1
                if s > best[0]:
                    best = (s, i, r["env_steps"])
        out.append({"window_means": {w: sum(v) / len(v) for w, v in sorted(by_window.items())}, "max": best,
                    "nonzero": nonzero, "evaluations": total})
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("points", nargs="+")
    p.add_argument("--window", type=int, default=1_000_000, help="env steps a window")
    args = p.parse_args(argv)
    rows = [read_jsonl(Path(d) / "eval.jsonl") for d in args.points]
    for t, s in enumerate(stats(rows, args.window)):
        means = " / ".join(f"{m:.3f}" for m in s["window_means"].values())
        v, i, steps = s["max"]
        print(f"task {t}: mean success per {args.window:,}-step window {means}; max {v:.3f} "
              f"(point {args.points[i] if i is not None else '-'}, {steps} env steps); nonzero in {s['nonzero']} of {s['evaluations']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python
"""Print chosen metrics of one or more runs side by side at matched env steps, as a markdown table.

    python experiments/repro/curves.py RUN [RUN ...] [--keys embedding/entropy entropy/policy ...]
                                       [--steps 20000,40000,80000]

Reads each run's ``metrics.jsonl`` (one record per compiled chunk) and, for every step in
``--steps``, the first record at or after it. A per-task metric (a list) prints as its values
joined by " / "; ``embedding/kl`` prints the KL between tasks 0 and 1. docs/results.md §4b
was made with it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from skill_mjx.plots import read_records

DEFAULT_KEYS = ("embedding/entropy", "embedding/kl", "entropy/policy", "trace/c_mean", "q/online")


def records(run: Path) -> list[dict]:
    recs = read_records(run)  # a live run's torn last line is dropped
    if not recs:
        raise SystemExit(f"error: no records in {run / 'metrics.jsonl'} (a run folder holds metrics.jsonl)")
    return recs


def show(value) -> str:
    if value is None:  # not logged in that record (a sweep point's records carry no update count)
        return "—"
    if isinstance(value, list):
        if value and isinstance(value[0], list):  # a task x task matrix: tasks 0 and 1
            return show(value[0][1]) if len(value) > 1 else "—"
        return " / ".join(show(v) for v in value)
    return f"{value:.4g}" if isinstance(value, float) else f"{value:,}"


def table(runs: list[Path], keys: list[str], steps: list[int]) -> str:
    rows = ["| run | env steps | updates | " + " | ".join(keys) + " |", "|" + " --- |" * (3 + len(keys))]
    for run in runs:
        recs = records(run)
        for s in steps:
            r = next((r for r in recs if r["env_steps"] >= s), None)
            if r is not None:
                rows.append(f"| {run} | {r['env_steps']:,} | {show(r.get('updates'))} | "
                            + " | ".join(show(r.get(k)) for k in keys) + " |")
    return "\n".join(rows)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--keys", nargs="+", default=list(DEFAULT_KEYS))
    p.add_argument("--steps", default="20000,40000,60000,80000,110000")
    a = p.parse_args(argv)
    print(table(a.runs, a.keys, [int(s) for s in a.steps.split(",") if s]))


if __name__ == "__main__":
    main()

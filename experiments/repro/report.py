"""The per-task markdown table the repro scripts print (pushstats.py, zread.py): one row a run and task."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path

from skill_mjx.metrics import write_json


def point_of(run: Path) -> dict:
    """A sweep point's settings (its point.json), or {} for a plain run."""
    return json.loads((run / "point.json").read_text()) if (run / "point.json").exists() else {}


def per_task_table(runs: Iterable[Path], stats: Callable[[Path], dict], row: Callable[[Path, dict, str, dict], str],
                   header: str, json_path: str | None = None) -> int:
    """For each run, ``stats(run)`` -> {task: numbers} and ``row(run, point, task, numbers)`` -> one markdown row,
    printed as it comes; the JSON {run: {task: numbers}} rewritten after every run (so a run cut short keeps the
    ones it finished); then `header` (its line, without the separator) and every row together. Returns 0."""
    rows, report = [], {}
    for run in map(Path, runs):
        report[str(run)] = res = stats(run)
        point = point_of(run)
        for task, s in res.items():
            rows.append(row(run, point, task, s))
            print(rows[-1], flush=True)
        if json_path:
            write_json(json_path, report)
    print(header)
    print("|" + " --- |" * (header.count("|") - 1))
    print("\n".join(rows))
    return 0

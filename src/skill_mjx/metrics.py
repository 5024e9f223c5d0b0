"""Metrics on the host: JSONL and CSV files in the run folder, and a progress line."""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def to_python(value: Any) -> Any:
    """numpy / jax scalars and arrays -> JSON-able Python values (NaN -> None)."""
    if isinstance(value, dict):
        return {k: to_python(v) for k, v in value.items()}
    arr = np.asarray(value)
    if arr.ndim == 0:
        v = arr.item()
        return None if isinstance(v, float) and not math.isfinite(v) else v
    return [to_python(x) for x in arr]


def flatten(record: dict[str, Any]) -> dict[str, Any]:
    """{'success': [0.1, 0.2]} -> {'success/0': 0.1, 'success/1': 0.2} for CSV columns."""
    out = {}
    for k, v in record.items():
        if isinstance(v, list):
            for i, x in enumerate(v):
                out.update(flatten({f"{k}/{i}": x}))
        else:
            out[k] = v
    return out


class MetricsWriter:
    """Appends one record per call to ``<name>.jsonl`` and ``<name>.csv``."""

    def __init__(self, run_dir: Path, name: str = "metrics"):
        self.jsonl = Path(run_dir) / f"{name}.jsonl"
        self.csv = Path(run_dir) / f"{name}.csv"
        self._columns: list[str] | None = None
        if self.csv.is_file():  # a resumed run appends to the rows kept, under their header
            with self.csv.open(newline="") as f:
                self._columns = next(csv.reader(f), None)

    def write(self, record: dict[str, Any]) -> None:
        record = to_python(record)
        with self.jsonl.open("a") as f:
            f.write(json.dumps(record) + "\n")
        flat = flatten(record)
        if self._columns is None:
            self._columns = list(flat)
            with self.csv.open("w", newline="") as f:
                csv.DictWriter(f, self._columns).writeheader()
        with self.csv.open("a", newline="") as f:
            csv.DictWriter(f, self._columns, extrasaction="ignore").writerow(flat)


def read_jsonl(path: Path, live: bool = False) -> list[dict[str, Any]]:
    """The records of a JSON-lines file. `live`: the file of a run still writing it, whose last
    line may be torn (half-written): that line is dropped; a bad line elsewhere still raises."""
    lines = [ln for ln in Path(path).read_text().splitlines() if ln.strip()]
    try:
        return [json.loads(ln) for ln in lines]
    except json.JSONDecodeError:
        if not live:
            raise
        return [json.loads(ln) for ln in lines[:-1]]


def write_json(path, obj: Any) -> None:
    """obj as indented JSON at path, whole or not at all: written beside it, then renamed over it, so a
    reader (or a run cut short mid-write) never sees half a file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    tmp.replace(path)


def duration(seconds: float) -> str:
    """A rough, readable span: "~40 s", "~12 min", "~3 h 05 min"."""
    seconds = max(0.0, float(seconds))
    if seconds < 90:
        return f"~{seconds:.0f} s"
    minutes = round(seconds / 60)
    if minutes < 90:
        return f"~{minutes} min"
    return f"~{minutes // 60} h {minutes % 60:02d} min"


class Progress:
    """One line per report: steps, env steps/s, time left, return and success per task.

    Time left is the remaining steps at the wall-clock rate since the first report (the
    compile chunk, whose time is not counted), so evaluations and checkpoints are in it.
    """

    def __init__(self, total_steps: int, task_names: tuple[str, ...], stream=sys.stdout, clock=time.perf_counter):
        self.total = total_steps
        self.names = task_names
        self.stream = stream
        self.clock = clock
        self._since = None  # (steps, time) of the first report

    def report(self, steps: int, sps: float | None, ret, succ, extra: str = "") -> None:
        """sps=None: the first chunk of a process, whose time is mostly compilation."""
        now = self.clock()
        pct = 100.0 * steps / max(self.total, 1)
        fmt = lambda xs: " ".join(f"{n}={x:.2f}" if x is not None else f"{n}=-" for n, x in zip(self.names, xs))  # noqa: E731
        rate = "compiled, first chunk" if sps is None else f"{sps:,.0f} env steps/s"
        if self._since is None:
            self._since = (steps, now)
        elif self._since[0] < steps < self.total and now > self._since[1]:
            left = (self.total - steps) * (now - self._since[1]) / (steps - self._since[0])
            rate += f", {duration(left)} left"
        line = f"[{pct:5.1f}%] steps {steps:,}/{self.total:,} | {rate} | return {fmt(ret)} | success {fmt(succ)}"
        if extra:
            line += f" | {extra}"
        print(line, file=self.stream, flush=True)

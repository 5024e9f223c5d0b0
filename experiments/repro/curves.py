#!/usr/bin/env python
"""Print chosen metrics of one or more runs side by side at matched env steps, as a markdown table.

    python experiments/repro/curves.py RUN [RUN ...] [--keys embedding/entropy entropy/policy ...]
                                       [--steps 20000,40000,80000] [--plot OUT.png] [--labels A,B]
                                       [--window 50000 [--window-key return]]

Reads each run's ``metrics.jsonl`` (one record per compiled chunk) and, for every step in
``--steps``, the first record at or after it. A per-task metric (a list) prints as its values
joined by " / "; ``embedding/kl`` prints the KL between tasks 0 and 1. ``--plot`` also draws
every key over env steps, one panel a key, one line a run (a per-task metric: the mean over its
tasks; records without the key, such as chunks with no finished episode for ``return``, and,
for the learner's keys, chunks that did not learn, are skipped). ``--window W`` also prints a
per-task metric (``--window-key``, default ``return``) per window of W env steps: the mean over
the window's chunks and the range of the chunk values, per task. docs/results.md §4b–c and §4h
were made with it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from skill_mjx.plots import kl_series, plt, read_records, save_figure, series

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


def windows(runs: list[Path], key: str, width: int) -> str:
    """A per-task metric per window (lo, lo + width] of env steps: per task the mean of the chunks'
    values in it and their range (chunks without a value, e.g. no finished episode, skipped)."""
    rows = [f"| run | env steps | {key}: mean (min–max) per task |", "| --- | --- | --- |"]
    for run in runs:
        steps, vals = series(records(run), key)
        for lo in range(0, int(steps.max()) if len(steps) else 0, width):
            v = vals[(steps > lo) & (steps <= lo + width)]
            cols = [c[np.isfinite(c)] for c in v.T]
            if not any(len(c) for c in cols):
                continue
            cell = " / ".join(f"{c.mean():.4g} ({c.min():.4g}–{c.max():.4g})" if len(c) else "—" for c in cols)
            rows.append(f"| {run} | {lo // 1000}–{(lo + width) // 1000} k | {cell} |")
    return "\n".join(rows)


def curve(recs: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, values) of one key as `plot` draws it: a per-task metric's mean over the tasks
    that have a value (`plots.series`), ``embedding/kl`` as KL(0 ‖ 1) (`plots.kl_series`); the
    learner's keys only from chunks that learned (``learner/ready_frac`` > 0; the acting ones, return,
    success and the env's env/<name>, from every chunk)."""
    if key not in ("return", "success") and not key.startswith("env/"):
        recs = [r for r in recs if r.get("learner/ready_frac", 1.0) > 0]
    if key == "embedding/kl":
        steps, kl = kl_series(recs)
        return (steps, kl[:, 1]) if kl.shape[1] > 1 else (steps[:0], steps[:0])
    steps, vals = series(recs, key)
    keep = ~np.all(np.isnan(vals), axis=1)
    return steps[keep], np.nanmean(vals[keep], axis=1)


def plot(runs: list[Path], keys: list[str], labels: list[str], out: Path) -> Path:
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 2.8), squeeze=False)
    for i, (run, label) in enumerate(zip(runs, labels)):
        recs = records(run)
        for ax, key in zip(axes[0], keys):
            steps, values = curve(recs, key)
            if len(steps):
                ax.plot(steps / 1e3, values, lw=0.9, color=f"C{i}", label=label)
    for ax, key in zip(axes[0], keys):
        ax.set_title(key + (" (0 ‖ 1)" if key == "embedding/kl" else ""), fontsize=8)
        ax.set_xlabel("env steps (k)", fontsize=7)
        ax.tick_params(labelsize=6)
        if key == "embedding/kl":
            ax.set_yscale("symlog", linthresh=1.0)
    axes[0, 0].legend(fontsize=6)
    return save_figure(fig, out, dpi=110)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--keys", nargs="+", default=list(DEFAULT_KEYS))
    p.add_argument("--steps", default="20000,40000,60000,80000,110000")
    p.add_argument("--plot", type=Path, help="also draw the keys over env steps into this PNG")
    p.add_argument("--labels", help="comma-separated legend names of the runs (default: their folder names)")
    p.add_argument("--window", type=int, default=0, help="also print --window-key per window of this many env steps")
    p.add_argument("--window-key", default="return", help="the per-task metric of --window (default: return)")
    a = p.parse_args(argv)
    labels = a.labels.split(",") if a.labels else [r.name for r in a.runs]
    if len(labels) != len(a.runs):
        p.error(f"--labels names {len(labels)} runs, {len(a.runs)} were given")
    if a.window < 0:
        p.error(f"--window must be a positive number of env steps (0: no window table), got {a.window}")
    steps = [int(s) for s in a.steps.split(",") if s]
    if steps:  # --steps "": the window table alone
        print(table(a.runs, a.keys, steps))
    if a.window:
        print(windows(a.runs, a.window_key, a.window))
    if a.plot:
        print(f"wrote {plot(a.runs, a.keys, labels, a.plot)}")


if __name__ == "__main__":
    main()

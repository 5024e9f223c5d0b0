#!/usr/bin/env python
"""What p(z|t) of a pretraining run looks like: per task and dimension, as a markdown table.

    python experiments/repro/embedding.py RUN [RUN ...] [--json OUT]

RUN: run folders or exported skill points (`fig4.py`'s DIR/skills/<name>/points/<i>). For a Gaussian
embedding, each task's mean and log std per dimension, marking a log std held at its bound
(``embeddings.LOG_STD_MIN`` / the run's ``embedding_log_std_max``, "min" / "max"), and each dimension's share of
KL(p(z|t0) ‖ p(z|t1)) between the first two tasks (the diagonal Gaussians' KL is a sum over the
dimensions, so one dimension carrying it shows); for a Bernoulli one, each bit's probability
sigmoid(logit). The training log's ``embedding/kl`` and ``embedding/entropy`` are the totals; this shows
which dimensions make them (docs/results.md §4s: springwall's p(z|t) with two of three dimensions at the
upper bound of the std and the tasks told apart, where they are, by one dimension at the lower bound).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from skill_mjx import load
from skill_mjx.checkpoint import CheckpointError
from skill_mjx.embeddings import LOG_STD_MAX, LOG_STD_MIN, Gaussian, RelaxedBernoulli
from skill_mjx.metrics import write_json


def gaussian_kl_per_dim(m0, s0, m1, s1) -> np.ndarray:
    """KL(N(m0, e^{2 s0}) ‖ N(m1, e^{2 s1})) of each dimension (log stds s0, s1), closed form; their sum is
    the diagonal Gaussians' KL."""
    m0, s0, m1, s1 = (np.asarray(x, np.float64) for x in (m0, s0, m1, s1))
    return s1 - s0 + 0.5 * (np.exp(2 * (s0 - s1)) + (m1 - m0) ** 2 * np.exp(-2 * s1) - 1.0)


def at_bound(log_std, upper: float = LOG_STD_MAX, tol: float = 1e-3) -> list[str]:
    """Per dimension: "min" / "max" where the log std sits at its lower bound (``embeddings.LOG_STD_MIN``) or
    at ``upper`` (the run's ``embedding_log_std_max``, by default the shared ``LOG_STD_MAX``), else ""."""
    return ["min" if s <= LOG_STD_MIN + tol else "max" if s >= upper - tol else "" for s in np.asarray(log_std)]


def describe(dist, task_names, upper: float = LOG_STD_MAX) -> dict:
    """{kind, tasks: {name: per-dimension parameters}, kl_dims (Gaussian, the first two tasks)} of p(z|t)
    for every task at once (`dist`: the embedding's distribution over a batch of the task ids 0..T-1;
    `upper`: the upper bound of its log std, the run's ``embedding_log_std_max``)."""
    if isinstance(dist, Gaussian):
        mean, log_std = np.asarray(dist.mean, np.float64), np.asarray(dist.log_std, np.float64)
        tasks = {n: {"mean": mean[i].tolist(), "log_std": log_std[i].tolist(), "at_bound": at_bound(log_std[i], upper)}
                 for i, n in enumerate(task_names)}
        out = {"kind": "gaussian", "log_std_max": upper, "tasks": tasks}
        if len(task_names) > 1:
            out["kl_dims"] = gaussian_kl_per_dim(mean[0], log_std[0], mean[1], log_std[1]).tolist()
        return out
    if isinstance(dist, RelaxedBernoulli):
        p = 1.0 / (1.0 + np.exp(-np.asarray(dist.logits, np.float64)))
        return {"kind": "bernoulli", "tasks": {n: {"p": p[i].tolist()} for i, n in enumerate(task_names)}}
    return {"kind": type(dist).__name__.lower(), "tasks": {}}


def rows(run: str, d: dict) -> list[str]:
    if d["kind"] == "gaussian":
        kl = d.get("kl_dims")  # printed on the first task's rows
        return [f"| {run} | {name} | {j} | {m:.3f} | {s:.3f}{' (' + b + ')' if b else ''} | "
                f"{f'{kl[j]:.3g}' if kl is not None and k == 0 else ''} |"
                for k, (name, t) in enumerate(d["tasks"].items())
                for j, (m, s, b) in enumerate(zip(t["mean"], t["log_std"], t["at_bound"]))]
    if d["kind"] == "bernoulli":
        return [f"| {run} | {name} | {j} | p = {p:.3f} | | |" for name, t in d["tasks"].items() for j, p in enumerate(t["p"])]
    return [f"| {run} | — | — | no embedding ({d['kind']}) | | |"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--json", help="also write {run: description} to this file")
    args = p.parse_args(argv)
    report, lines, uppers = {}, [], set()
    for run in args.runs:
        try:
            model = load(Path(run))
        except (CheckpointError, OSError, ValueError) as e:  # not a run folder, no checkpoint yet, damaged
            raise SystemExit(f"error: {run}: {e}") from None
        if getattr(model, "kind", "") == "transfer":
            raise SystemExit(f"{run} is a transfer run; embedding.py reads a pretraining run's p(z|t)")
        names = list(model.env.task_names)
        upper = float(model.config.embedding_log_std_max)
        report[run] = d = describe(model.nets.embed(model.params.embedding, jnp.arange(len(names))), names, upper)
        lines += rows(run, d)
        uppers.add(upper)
    bounds = ", ".join(f"{u:g}" for u in sorted(uppers))
    print(f"| run | task | dim | mean (Bernoulli: p) | log std (bounds {LOG_STD_MIN:g}, {bounds}) | "
          "KL(t0 ‖ t1) of the dim |")
    print("| --- | --- | --- | --- | --- | --- |")
    print("\n".join(lines))
    if args.json:
        write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())

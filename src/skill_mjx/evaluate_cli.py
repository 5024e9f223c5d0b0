"""``make eval RUN=<dir> [TASK=...]``: the fixed evaluation protocol over runs and seeds.

    python -m skill_mjx.evaluate_cli --run DIR [--task NAME] [--episodes E] [--samples S] [--random]

RUN is a run folder, a sweep folder (its ``points/<i>``) or a folder of run
folders. Runs that differ only in ``seed`` (and their names) are the seeds of
one setting; each setting gets its own rows. Every run is evaluated with
`skill_mjx.evaluation.make_evaluator` (through `skill_mjx.api`): for each task,
``samples`` embeddings z ~ p(z|t) × ``episodes`` episodes, mean actions, z held,
success = the task's ``success`` metric at the last step; the key is
PRNGKey(10_000 + seed), the one training-time evaluation uses, so with the
run's own ``eval_episodes``/``eval_samples`` (the defaults) the numbers equal
the last line of its eval.jsonl.

95% intervals (`summarise`):
* several seeds: per-seed success rate and mean return, then mean ± t-based
  interval across seeds, mean ± t_{0.975, k−1}·sd/√k (sd with k−1; success
  clipped to [0, 1]);
* one seed: success by the Wilson score interval over the n = samples ×
  episodes episodes of each task (binomial), return by the t interval over
  those episodes. Episodes that share a z are correlated (mean actions, small
  start noise), so this interval is optimistic; prefer several seeds.

``--task`` keeps the runs trained on that task or family, or, if it names one
of the runs' tasks (``left``), only that task's rows. The table is printed
last; the JSON report goes to ``<RUN>/eval-report.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

Z95 = 1.959963984540054
# two-sided 95% Student-t quantiles t_{0.975, df} for df = 1..30
_T975 = (12.706204736, 4.302652730, 3.182446305, 2.776445105, 2.570581836, 2.446911851, 2.364624252,
         2.306004135, 2.262157163, 2.228138852, 2.200985160, 2.178812830, 2.160368656, 2.144786688,
         2.131449546, 2.119905299, 2.109815578, 2.100922040, 2.093024054, 2.085963447, 2.079613845,
         2.073873068, 2.068657610, 2.063898562, 2.059538553, 2.055529439, 2.051830516, 2.048407142,
         2.045229642, 2.042272456)
IGNORED_FOR_GROUPING = ("seed", "run_name", "run_dir")


def t975(df: int) -> float:
    """t_{0.975, df}: the table for df ≤ 30, else the Cornish–Fisher expansion (error < 1e-4)."""
    if df < 1:
        raise ValueError(f"t quantile needs df >= 1, got {df}")
    if df <= 30:
        return _T975[df - 1]
    z = Z95
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2) \
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * df**3)


def wilson(successes: float, n: int) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion."""
    if n <= 0:
        return (math.nan, math.nan)
    p, z2 = successes / n, Z95**2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def t_interval(values) -> tuple[float, float, float]:
    """(mean, lo, hi): mean ± t_{0.975, n−1}·sd/√n; (mean, nan, nan) for one value."""
    x = np.asarray(values, float)
    mean = float(np.mean(x))
    if x.size < 2:
        return mean, math.nan, math.nan
    half = t975(x.size - 1) * float(np.std(x, ddof=1)) / math.sqrt(x.size)
    return mean, mean - half, mean + half


def summarise(episode_success, episode_return, task_names) -> list[dict]:
    """Per-task rows from per-seed outcomes.

    episode_success, episode_return: one [T, n] array per seed (0/1 outcomes, returns).
    Returns [{task, seeds, episodes, interval, success: {mean, lo, hi, per_seed}, return: {...}}].
    """
    succ = [np.asarray(s, float) for s in episode_success]
    ret = [np.asarray(r, float) for r in episode_return]
    rows = []
    for t, name in enumerate(task_names):
        s_t, r_t = [s[t] for s in succ], [r[t] for r in ret]
        per_seed_s = [float(np.mean(x)) for x in s_t]
        per_seed_r = [float(np.mean(x)) for x in r_t]
        if len(succ) == 1:
            k, n = float(np.sum(s_t[0])), int(s_t[0].size)
            lo, hi = wilson(k, n)
            success = {"mean": k / n, "lo": lo, "hi": hi}
            m, rlo, rhi = t_interval(r_t[0])
            interval = "wilson over episodes (success), t over episodes (return); one seed"
        else:
            m_s, lo, hi = t_interval(per_seed_s)
            success = {"mean": m_s, "lo": max(0.0, lo), "hi": min(1.0, hi)}
            m, rlo, rhi = t_interval(per_seed_r)
            interval = f"t across {len(succ)} seeds (mean ± t·sd/√k)"
        rows.append({
            "task": name, "seeds": len(succ), "episodes": int(sum(x.size for x in s_t)), "interval": interval,
            "success": {**success, "per_seed": per_seed_s},
            "return": {"mean": m, "lo": rlo, "hi": rhi, "per_seed": per_seed_r},
        })
    return rows


# ------------------------------------------------------------------ run folders


def find_runs(path) -> list[Path]:
    """Run folders (config.yaml + checkpoints/) in `path`: itself, its sweep points, or its sub-folders."""
    path = Path(path)
    if not path.is_dir():
        raise SystemExit(f"eval: {path} is not a folder")

    def is_run(p: Path) -> bool:
        return (p / "config.yaml").is_file() and (p / "checkpoints").is_dir()

    if is_run(path):
        return [path]
    runs = []
    for sub in sorted(path.iterdir(), key=lambda p: (len(p.name), p.name)):
        if sub.name == "points" and sub.is_dir():
            runs += sorted((p for p in sub.iterdir() if is_run(p)), key=lambda p: (len(p.name), p.name))
        elif sub.is_dir() and is_run(sub):
            runs.append(sub)
        elif sub.is_dir() and (sub / "points").is_dir():
            runs += find_runs(sub)
    if not runs:
        raise SystemExit(f"eval: no run folder (config.yaml and checkpoints/) in {path}")
    return runs


def setting_of(run_dir: Path) -> dict:
    """What identifies a run's setting: its config without seed and names, plus transfer.json."""
    from skill_mjx.train import read_run_config

    cfg = read_run_config(run_dir).to_dict()
    setting = {k: v for k, v in cfg.items() if k not in IGNORED_FOR_GROUPING}
    info = run_dir / "transfer.json"
    if info.is_file():
        t = json.loads(info.read_text())
        setting["transfer"] = {"family": t.get("family"), "method": t.get("method")}
    return setting


def group_runs(runs: list[Path]) -> list[dict]:
    """[{label, setting, runs}] — runs of one setting are its seeds; label = what differs between settings."""
    groups: dict[str, dict] = {}
    for r in runs:
        s = setting_of(r)
        groups.setdefault(json.dumps(s, sort_keys=True, default=str), {"setting": s, "runs": []})["runs"].append(r)
    out = list(groups.values())
    keys = sorted({k for g in out for k in g["setting"]})
    differ = [k for k in keys if len({json.dumps(g["setting"].get(k), default=str) for g in out}) > 1]
    for g in out:
        s = g["setting"]
        base = s["transfer"]["method"] + " on " + s["task"] if "transfer" in s else s["task"]
        extra = ", ".join(f"{k}={s.get(k)}" for k in differ if k not in ("task", "transfer"))
        g["label"] = f"{base} ({extra})" if extra else base
    return out


def _task_filter(task: str | None, groups: list[dict]):
    """(groups kept, per-task name or None) for --task."""
    if not task:
        return groups, None
    from skill_mjx import envs

    try:
        resolved = {envs.resolve(task), envs.resolve(task, "transfer") if task in envs.FAMILIES else None}
    except envs.UnknownTaskError:
        resolved = set()
    kept = [g for g in groups if g["setting"]["task"] in resolved
            or g["setting"].get("transfer", {}).get("family") == task]
    if kept:
        return kept, None
    names = {n for g in groups for n in _task_names(g)}
    if task in names:
        return groups, task
    raise SystemExit(f"eval: TASK={task!r} is neither the task of a run here nor one of its tasks "
                     f"({', '.join(sorted(names))})")


def _task_names(group) -> tuple[str, ...]:
    from skill_mjx import envs

    s = group["setting"]
    return envs.make(s["transfer"]["family"], stage="transfer").task_names if "transfer" in s else envs.make(s["task"]).task_names


# ------------------------------------------------------------------ the report


def evaluate_runs(path, task: str | None = None, episodes: int | None = None, samples: int | None = None,
                  random: bool = False, verbose: bool = True) -> dict:
    """Evaluate every run under `path`; returns the report (also written to ``<path>/eval-report.json``)."""
    from skill_mjx import api
    from skill_mjx.metrics import to_python

    groups, only = _task_filter(task, group_runs(find_runs(path)))
    report = {"run": str(path), "protocol": {}, "groups": []}
    for g in groups:
        succ, ret, per_run, model = [], [], [], None
        for r in g["runs"]:
            if verbose:
                print(f"eval: {r}", flush=True)
            model = api.load(r)
            ev = model.evaluate(episodes, samples)
            succ.append(ev["episode_success"])
            ret.append(ev["episode_return"])
            per_run.append({"run": str(r), "seed": model.config.seed,
                            "success": to_python(ev["success"]), "return": to_python(ev["return"])})
        names = model.env.task_names
        rows = summarise(succ, ret, names)
        if only is not None:
            rows = [row for row in rows if row["task"] == only]
        entry = {"label": g["label"], "runs": per_run, "tasks": rows,
                 "episodes_per_sample": int(episodes or model.config.eval_episodes),
                 "samples_per_task": int(samples or model.config.eval_samples)}
        if random:
            entry["random"] = _random_baseline(model, names, int(np.asarray(succ[0]).shape[1]))
        report["groups"].append(entry)
    report["protocol"] = {
        "module": "skill_mjx.evaluation.make_evaluator", "actions": "policy mean (tanh)", "z": "held for the episode",
        "success": "task success metric at the last step", "key": "PRNGKey(10_000 + seed)",
        "intervals": "95%: t across seeds (several seeds); Wilson (success) / t (return) over episodes (one seed)",
    }
    out = (Path(path) if Path(path).is_dir() else Path(path).parent) / "eval-report.json"
    out.write_text(json.dumps(to_python(report), indent=1))
    report["path"] = str(out)
    return report


def _random_baseline(model, names, n: int) -> list[dict]:
    import jax

    from skill_mjx.evaluation import evaluate_random

    env = getattr(model, "train_env", model.env)
    L = model.config.episode_length or env.episode_length
    ev = jax.device_get(evaluate_random(env, L, jax.random.PRNGKey(20_000), n))
    return [{"task": t, "success": float(s), "return": float(r)} for t, s, r in zip(names, ev["success"], ev["return"])]


def _fmt(d: dict, digits: int = 2) -> str:
    lo, hi = d.get("lo"), d.get("hi")
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{d['mean']:.{digits}f}"
    return f"{d['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def format_table(report: dict) -> str:
    """One row per setting and task: seeds, episodes, success and return with their 95% intervals."""
    header = ("setting", "task", "seeds", "episodes", "success [95% CI]", "return [95% CI]", "CI")
    rows = []
    for g in report["groups"]:
        for row in g["tasks"]:
            how = "t, seeds" if row["seeds"] > 1 else "Wilson/t, episodes"
            rows.append((g["label"], row["task"], str(row["seeds"]), str(row["episodes"]),
                         _fmt(row["success"]), _fmt(row["return"]), how))
        for rnd in g.get("random", []):
            rows.append((g["label"] + " [random actions]", rnd["task"], "-", "-", f"{rnd['success']:.2f}",
                         f"{rnd['return']:.2f}", "-"))
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    legend = ("CI: 't, seeds' = mean ± t_{0.975,k-1}·sd/√k across the k seeds (success clipped to [0, 1]); "
              "'Wilson/t, episodes' = one seed: Wilson score interval (success), t interval (return) over its episodes")
    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, rows), legend])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m skill_mjx.evaluate_cli", description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="run folder, sweep folder, or folder of runs (= seeds)")
    p.add_argument("--task", default=None, help="keep runs of this task/family, or only this task's rows")
    p.add_argument("--episodes", type=int, default=None, help="episodes per embedding sample (default: the run's eval_episodes)")
    p.add_argument("--samples", type=int, default=None, help="embedding samples per task (default: the run's eval_samples)")
    p.add_argument("--random", action="store_true", help="add the random-action baseline under the same protocol")
    args = p.parse_args(argv)
    from skill_mjx.envs import import_task_modules_or_report

    if (rc := import_task_modules_or_report()) is not None:  # SKILL_MJX_TASK_MODULES: tasks of one's own
        return rc
    from skill_mjx.checkpoint import CheckpointError
    from skill_mjx.config import ConfigError

    try:
        report = evaluate_runs(args.run, args.task, args.episodes, args.samples, args.random)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"report: {report['path']}")
    print(format_table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())

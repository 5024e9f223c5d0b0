"""Per point of one pointmass.py experiment: where its 100 embedding samples end, goal by goal.

    python experiments/repro/goals.py OUT EXPERIMENT [--keys alpha1 alpha2 seed]

Reads ``OUT/pointmass-results.json`` and ``OUT/<EXPERIMENT>-trajectories.npz`` (what
``pointmass.py --out OUT`` writes) and prints a markdown table: the point's grid values, its success,
the episodes of the 100 that end in each goal disc (goal 0 up, 1 right, 2 down, 3 left on the 4-goal
task; the analysis's own count, `pointmass.reached_goal`), the inference error, the trajectory spread
and H[p(z|t)] at the first and last logged chunk.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from skill_mjx import envs

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pointmass import reached_goal  # noqa: E402


def goal_counts(reached: np.ndarray) -> str:
    """'2: goal 0 ×80, goal 3 ×19' (goals reached, then the episodes ending in each, most first)."""
    c = Counter(int(g) for g in reached if g >= 0)
    parts = ", ".join(f"goal {g} ×{n}" for g, n in sorted(c.items(), key=lambda gn: (-gn[1], gn[0])))
    return f"{len(c)}: {parts}" if c else "0"


def rows(results: dict, trajectories, experiment: str, keys: list[str]) -> list[str]:
    entry = results["experiments"][experiment]
    env = None
    out = []
    for i, p in enumerate(entry["points"]):
        env = envs.make(p["task"]) if env is None else env
        reached = reached_goal(trajectories[f"point{i}_traj"], env)
        h = [float(np.mean(e)) for e in p["entropy"]]
        cells = [str(p[k]) for k in keys] + [" / ".join(f"{s:.2f}" for s in p["success"]), goal_counts(reached),
                                             f"{p['inference_error_mean']:.3f}", f"{p['trajectory_spread']:.3f}",
                                             f"{h[0]:.2f} → {h[-1]:.2f}"]
        out.append("| " + " | ".join(cells) + " |")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="pointmass.py's --out folder")
    p.add_argument("experiment", help="an entry of its results, e.g. 4goal-gaussian-long")
    p.add_argument("--keys", nargs="+", default=["alpha1", "alpha2", "seed"], help="grid values to show")
    a = p.parse_args(argv)
    out = Path(a.out)
    results = json.loads((out / "pointmass-results.json").read_text())
    if a.experiment not in results["experiments"]:
        p.error(f"{a.experiment} is not in {out / 'pointmass-results.json'} (it has {', '.join(results['experiments'])})")
    with np.load(out / f"{a.experiment}-trajectories.npz") as trajectories:
        body = rows(results, trajectories, a.experiment, a.keys)
    print("| " + " | ".join(a.keys + ["success", "goals reached: episodes of 100 in each", "inference error",
                                     "spread", "H[p(z|t)] first → last"]) + " |")
    print("|" + " --- |" * (len(a.keys) + 5))
    print("\n".join(body))
    return 0


if __name__ == "__main__":
    sys.exit(main())

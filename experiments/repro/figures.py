"""Figures and the summary tables for docs/results.md.

    python experiments/repro/figures.py --results DIR --out docs/figures --tag cpu   # pointmass.py's output
    python experiments/repro/figures.py --fig4 DIR/fig4-results.json --out docs/figures --tag cpu   # fig4.py's
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from skill_mjx.envs import pointmass  # noqa: E402
from skill_mjx.plots import save_figure  # noqa: E402

GOALS = [pointmass.UP, pointmass.RIGHT, pointmass.DOWN, pointmass.LEFT]


def trajectories(results: dict, name: str, npz: Path, out: Path, tag: str) -> Path:
    exp = results["experiments"][name]
    arrays = np.load(npz)
    points = exp["points"]
    cols = min(3, len(points))
    rows = -(-len(points) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.7 * rows + 0.4), squeeze=False)
    for ax in axes.flat[len(points):]:
        ax.axis("off")
    for i, (ax, p) in enumerate(zip(axes.flat, points)):
        traj = arrays[f"point{i}_traj"]
        for g in GOALS:
            ax.add_patch(plt.Circle(g, pointmass.GOAL_RADIUS, color="0.85"))
        for tr in traj:
            ax.plot(tr[:, 0], tr[:, 1], lw=0.6, alpha=0.5)
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        a3 = f" α3={p['alpha3']}" if "alpha3" in p else ""
        a1 = f"α1={p['alpha1']:g} " if "alpha1" in p else ""
        zp = f", z every {p['z_period']}" if p.get("z_period") else ""  # resampled in pretraining
        ax.set_title(f"{a1}α2={p['alpha2']}{a3}\n{_lr(p)}{zp} seed {p['seed']}: {p['n_goals_reached']} goal(s)", fontsize=8)
    fig.suptitle(f"{name}: 100 embedding samples per task,\nmean actions ({tag})", fontsize=9)
    top = 1 - 0.45 / fig.get_figheight()  # the two-line title's own band, whatever the grid's height
    return save_figure(fig, out / f"{name}-{tag}.png", dpi=110 if len(points) <= 9 else 70, rect=(0, 0, 1, top))  # big grids: small files


def _first(x):
    return x[0] if isinstance(x, list) else x


def _lr(p: dict) -> str:
    """The embedding's rate, with its fast-then-slow switch where one was set."""
    if "lr_embedding" not in p:
        return ""
    switch = p.get("lr_embedding_switch") or 0
    if switch >= 1e8:  # a switch never reached: p(z|t) at the policy's rate throughout
        return "lr_z = lr_π"
    return f"lr_z {p['lr_embedding']:g}" + (f" after {switch:g} upd" if switch > 0 else "")


def kl_curves(results: dict, out: Path, tag: str) -> Path | None:
    """KL(p(z|t_0) || p(z|t_j)) over training for every multi-task experiment: one small panel per
    point (one line per j, the same colour for the same j), so that many points stay readable."""
    panels = [(n, p) for n, e in results["experiments"].items() for p in e["points"]
              if p.get("kl") and len(p["kl"][0]) > 1]
    if not panels:
        return None
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.8 * cols, 2.3 * rows + 0.5), squeeze=False, sharey=True)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (name, p) in zip(axes.flat, panels):
        kl = np.asarray(p["kl"])  # [chunks, T, T]
        for j in range(1, kl.shape[1]):
            ax.plot(np.asarray(p["kl_steps"]) / 1e3, np.maximum(kl[:, 0, j], 1e-3), lw=1, color=f"C{j - 1}",
                    label=f"KL(t0‖t{j})")
        ax.set_yscale("log")
        a2 = f"α2 {p['alpha2']:g} " if "alpha2" in p else ""
        ax.set_title(f"{name}\n{a2}{_lr(p)} s{p['seed']}", fontsize=6)
        ax.tick_params(labelsize=6)
    axes.flat[0].legend(fontsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("env steps (k)", fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("KL (nats)", fontsize=7)
    return save_figure(fig, out / f"kl-{tag}.png", dpi=100)


def entropy_curves(results: dict, out: Path, tag: str) -> Path | None:
    """H[p(z|t)] (task 0) over training for every point of every experiment that logged it."""
    exps = {n: e for n, e in results["experiments"].items() if any(p.get("entropy") for p in e["points"])}
    if not exps:
        return None
    fig, axes = plt.subplots(1, len(exps), figsize=(3.4 * len(exps), 2.8), squeeze=False)
    for ax, (name, exp) in zip(axes.flat, exps.items()):
        for p in exp["points"]:
            if p.get("entropy"):
                ax.plot(np.asarray(p["kl_steps"]) / 1e3, [_first(h) for h in p["entropy"]], lw=1,
                        label=f"α1 {p['alpha1']:g} α2 {p['alpha2']:g}"
                        + f" {_lr(p)} s{p['seed']}")
        ax.set_title(name, fontsize=8)
        ax.set_xlabel("env steps (k)", fontsize=7)
        ax.set_ylabel("H[p(z|t)] (nats)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=5)
    return save_figure(fig, out / f"entropy-{tag}.png", dpi=110)


def table(results: dict) -> str:
    rows = ["| experiment | α1 | α2 | α3 | lr p(z|t) | seed | success per task | goals reached | inference error "
            "| spread: pooled (per task) | H[p(z|t)] first → last |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, exp in results["experiments"].items():
        for p in exp["points"]:
            succ = " / ".join(f"{s:.2f}" for s in p["success"])
            ent = p.get("entropy") or []
            h = f"{_first(ent[0]):.2f} → {_first(ent[-1]):.2f}" if ent else "—"
            per = p.get("trajectory_spread_per_task")  # results written before session 12 lack it
            spread = f"{p['trajectory_spread']:.3f}" + (f" ({' / '.join(f'{s:.3f}' for s in per)})" if per else "")
            rows.append(f"| {name} | {p.get('alpha1', '—')} | {p['alpha2']} | {p.get('alpha3', '—')} | {_lr(p) or '—'} "
                        f"| {p['seed']} | {succ} "
                        f"| {p['n_goals_reached']} | {p['inference_error_mean']:.3f} | {spread} | {h} |")
    return "\n".join(rows)


METHOD_ORDER = ("ours", "noinference", "taskid", "scratch")
METHOD_COLOURS = dict(zip(METHOD_ORDER, ("C0", "C1", "C2", "C3")))


def fig4(results: dict, out: Path, tag: str) -> Path:
    """Transfer success over env steps per method (paper Fig. 4): mean and min-max over seeds."""
    fig, ax = plt.subplots(figsize=(4.2, 3.0))
    for method in METHOD_ORDER:
        runs = results["transfer"].get(method)
        if not runs:
            continue
        steps = np.asarray([s for s, _ in runs[0]["evals"]]) / 1e3
        succ = np.asarray([[v for _, v in r["evals"]] for r in runs])
        line, = ax.plot(steps, succ.mean(0), lw=1.5, color=METHOD_COLOURS[method], label=f"{method} ({len(runs)} seeds)")
        ax.fill_between(steps, succ.min(0), succ.max(0), color=line.get_color(), alpha=0.15)
    ax.set_title(f"{results['family']}: transfer ({results['device']})", fontsize=8)
    ax.set_xlabel("env steps of the transfer task (k)", fontsize=7)
    ax.set_ylabel("eval success", fontsize=7)
    ax.set_ylim(-0.03, 1.03)
    ax.tick_params(labelsize=6)
    ax.legend(fontsize=6)
    return save_figure(fig, out / f"fig4-{results['family']}-{tag}.png", dpi=110)


def fig4_pretraining(results: dict, logs: Path, out: Path, tag: str) -> Path:
    """Pretraining curves of fig4.py's points from its copied logs (``<family>-logs``): per task,
    training return (episodes ended in each chunk, a running mean) and eval success; a line a point,
    coloured by method."""
    from skill_mjx.metrics import read_jsonl

    fam = results["family"]
    alpha3s = results.get("alpha3") or []  # fig4.py --alpha3: one line style per α3 value when several
    styles = ("-", "--", ":", "-.")
    groups: dict[tuple[str, float | None], list[tuple[str, int]]] = {}  # (method, its α3 when several)
    for name, summary in results["pretrain"].items():
        for i, s in enumerate(summary):
            method = "taskid" if name.endswith("-taskid") else ("ours" if s["point"].get("alpha2", 0) > 0 else "noinference")
            a3 = s["point"]["alpha3"] if len(alpha3s) > 1 and method != "taskid" else None
            groups.setdefault((method, a3), []).append((name, i))
    style = lambda a3: "-" if a3 is None else styles[alpha3s.index(a3) % len(styles)]  # noqa: E731
    order = lambda g: (METHOD_ORDER.index(g[0]), -1 if g[1] is None else alpha3s.index(g[1]))  # noqa: E731
    tasks = len(next(iter(results["pretrain"].values()))[0]["success"])
    fig, axes = plt.subplots(2, tasks, figsize=(3.0 * tasks, 4.6), squeeze=False)
    for method, a3 in sorted(groups, key=order):
        ls = style(a3)
        for name, i in groups[method, a3]:
            m, ev = read_jsonl(logs / f"{name}-{i}-metrics.jsonl"), read_jsonl(logs / f"{name}-{i}-eval.jsonl")
            for t in range(tasks):
                pts = [(r["env_steps"] / 1e6, r["return"][t]) for r in m if r["return"][t] is not None]
                if pts:
                    x, y = np.asarray(pts).T
                    k = max(1, len(y) // 20)  # a running mean over ~5 % of the run
                    y = np.convolve(y, np.ones(k) / k, mode="valid")
                    axes[0, t].plot(x[k - 1:], y, lw=0.8, ls=ls, color=METHOD_COLOURS[method], alpha=0.8)
                axes[1, t].plot([r["env_steps"] / 1e6 for r in ev], [r["success"][t] for r in ev], lw=0.8, ls=ls,
                                marker=".", color=METHOD_COLOURS[method], alpha=0.8)
    for t in range(tasks):
        axes[0, t].set_title(f"{fam} pretraining task {t}: return", fontsize=7)
        axes[1, t].set_title(f"task {t}: eval success", fontsize=7)
        axes[1, t].set_xlabel("env steps a point (M)", fontsize=7)
        axes[1, t].set_ylim(-0.03, 1.03)
        for ax in axes[:, t]:
            ax.tick_params(labelsize=6)
    handles = [plt.Line2D([], [], color=METHOD_COLOURS[m], ls=style(a3),
                          label=f"{m}{'' if a3 is None else f' α3={a3:g}'} ({len(groups[m, a3])} seeds)")
               for m, a3 in sorted(groups, key=order)]
    axes[0, 0].legend(handles=handles, fontsize=6)
    fig.suptitle(f"{fam} pretraining ({results['device']})", fontsize=8)
    return save_figure(fig, out / f"fig4-{fam}-pretraining-{tag}.png", dpi=110)


def fig4_table(results: dict) -> str:
    """Per method: final success per seed, the first evaluation at success >= 0.8, and the
    pretraining points' final success per task."""
    rows = ["| method | final success per seed | env steps to 0.8 (per seed) |", "| --- | --- | --- |"]
    for method in METHOD_ORDER:
        runs = results["transfer"].get(method) or []
        if not runs:
            continue
        final = " / ".join(f"{r['evals'][-1][1]:.2f}" for r in runs)
        reach = " / ".join(next((f"{s / 1e3:g} k" for s, v in r["evals"] if v >= 0.8), "—") for r in runs)
        rows.append(f"| {method} | {final} | {reach} |")
    rows += ["", "| pretraining point | final success per task |", "| --- | --- |"]
    for name, summary in results["pretrain"].items():
        for s in summary:
            rows.append(f"| {name} {s['point']} | {' / '.join(f'{v:.2f}' for v in s.get('success') or [])} |")
    return "\n".join(rows)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--results", help="pointmass.py's output folder")
    ap.add_argument("--fig4", help="fig4.py's fig4-results.json")
    ap.add_argument("--out", default="docs/figures")
    ap.add_argument("--tag", default="cpu")
    args = ap.parse_args()
    if not (args.results or args.fig4):
        ap.error("give --results DIR or --fig4 FILE")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.fig4:
        results = json.loads(Path(args.fig4).read_text())
        if results["transfer"]:
            print(fig4(results, out, args.tag))
        logs = Path(args.fig4).parent / f"{results['family']}-logs"
        if logs.is_dir():
            print(fig4_pretraining(results, logs, out, args.tag))
        print(fig4_table(results))
        if not args.results:
            return
    res_dir = Path(args.results)
    results = json.loads((res_dir / "pointmass-results.json").read_text())
    for name in results["experiments"]:
        print(trajectories(results, name, res_dir / f"{name}-trajectories.npz", out, args.tag))
    print(entropy_curves(results, out, args.tag))
    print(kl_curves(results, out, args.tag))
    print(table(results))


if __name__ == "__main__":
    main()

"""Paper Fig. 4 in one call: pretrain, then transfer with all four methods, every seed vmapped.

    python experiments/repro/fig4.py --family springwall --out $OUT [--seeds 0,1,2]
        [--pre-set key=value ...] [--transfer-set key=value ...]

Families: the arm's springwall, lwall, railpush (a GPU job) and the point mass (left-right
skills, transfer to left-then-right; minutes on a CPU).
1. Pretraining, two vmapped sweeps over the family's experiment file ``<family>.yaml``: with the
   grid alpha2 = [the file's α2, 0] x seeds (``ours`` and ``noinference`` differ only in α2, a
   traced setting: one program), and with ``embedding: taskid`` x seeds (as ``<family>-taskid.yaml``).
   ``--alpha3 A,B`` adds an α3 axis to the first program (α3 is traced too): taskid pretrains with A
   and the transfers read the A points; the B points are pretrained beside them for comparison.
   ``--pre-set alpha2=A`` sets ours' α2 (and taskid's; noinference stays 0): a grid axis, so it is
   taken out of the plain settings, which `run_sweep` refuses for an axis (`grid_alphas`).
2. Transfer, four vmapped transfer sweeps (`skill_mjx.transfer.run_transfer_sweep`), one per method,
   every method at the same budget (``transfer-<family>.yaml`` plus ``--transfer-set``): ours from
   the α2 > 0 points, noinference from the α2 = 0 points, taskid from the taskid points, scratch
   over the same seeds.
With ``time_limit_s`` in ``--pre-set`` the ours/noinference sweep stops at that wall-clock limit,
and taskid then pretrains for the env steps it reached (the same budget; its own limit stays a
safety net). Each finished pretraining sweep is exported (`skill_mjx.export`: the networks without the
replay) to ``<out>/skills/<name>``, and the transfers read those exports.
Resumable: a stage already in ``<out>/fig4-results.json`` (a pretraining stage: with its skills
export still there) is not run again, so ``--stages pretrain-ours``, ``--stages pretrain-taskid,transfer --methods ours`` and so
on (calls with the same ``--out``) split the work. ``--extend`` goes on with an ours/noinference
pretraining that its ``time_limit_s`` stopped (a device call is short): its sweep resumes from the
points' checkpoints (`skill_mjx.sweep.resume_sweep`, the run folder must still be there) for another
``time_limit_s``, up to ``total_env_steps``, and is exported again (a pretraining that SIGINT/SIGTERM stopped, e.g.
``fig4_gpu.sh``'s ``STOP_S``, is saved where it stopped and extended the same way; the call then ends there; a
taskid or transfer stage that a signal stops is not kept and runs again on the next call; a signal that lands outside a
sweep's chunks is held until the stage it lands in is recorded, and the call ends there; an extended sweep that ended but
was not recorded, its call killed between the two, is taken as it is by the next ``--extend``, its seconds read from its
files' times); taskid then pretrains for the env
steps it reached. Once taskid has pretrained, ``--extend`` takes it on after ours, from its checkpoints, to the env steps
ours and noinference now have (with ``--stages pretrain-taskid``; until then taskid's transfer is skipped, so every method's
skills have one budget); an extended stage drops the transfers made at the earlier budget (ours': every skill
method's; taskid's: its own), and they run again. A call with another ``--transfer-set`` runs every transfer again, but
where only its ``time_limit_s`` differs (a safety cap) only the transfers the old cap stopped short run again, e.g. scratch's
(one decision a task step) under a larger cap. Compiled programs go to a persistent XLA cache (``--cache``, default ``<runs>/xla-cache``):
the ours and noinference transfer sweeps are the same program and compile once.
Writes ``<out>/fig4-results.json`` (per method and seed: the transfer evaluation curve; per
pretraining point: its final evaluation per task; wall time per stage) and copies each point's
small logs to ``<out>/<family>-logs/``. Run folders (checkpoints) stay
under ``--runs``. The figure: ``experiments/repro/figures.py --fig4 <out>/fig4-results.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import jax
import yaml

from skill_mjx import export
from skill_mjx.config import RESUME_MAY_CHANGE, from_dict, parse_overrides, read_file
from skill_mjx.metrics import read_jsonl, write_json
from skill_mjx.sweep import resume_sweep, run_sweep
from skill_mjx.train import StopFlag
from skill_mjx.transfer import run_transfer_sweep

HERE = Path(__file__).resolve().parents[1]
METHODS = ("ours", "noinference", "taskid", "scratch")


def _sweep_file(runs: Path, name: str, base: str, grid: dict, **settings) -> Path:
    """A sweep file over experiments/<base> (absolute path: the file lives with the runs)."""
    path = runs / f"sweep-{name}.yaml"
    path.write_text(yaml.safe_dump({"base": str(HERE / base), **settings, "grid": grid}))
    return path


def _unrecorded(run_dir: Path, recorded: list, target: int | None) -> tuple[list, float] | None:
    """A sweep segment that ended (its ``points.json`` written) after this script last recorded the stage,
    its call killed before the record (a signal waits for it, `main`): (the sweep's summary, the segment's
    seconds from ``config.yaml``, which a resume rewrites at its start, to ``points.json``), or None. A summary
    short of ``target`` that a signal stopped is not taken: resuming goes on with it."""
    summary_file, config_file = run_dir / "points.json", run_dir / "config.yaml"
    if not summary_file.is_file() or not config_file.is_file():
        return None
    summary = json.loads(summary_file.read_text())
    if summary[0]["env_steps"] <= recorded[0]["env_steps"]:
        return None
    if target is not None and summary[0].get("interrupted") and summary[0]["env_steps"] < int(target):
        return None
    return summary, max(0.0, summary_file.stat().st_mtime - config_file.stat().st_mtime)


def _without(settings: dict, key: str) -> dict:
    return {k: v for k, v in settings.items() if k != key}


def _set_aside(runs: Path, name: str) -> None:
    """A run folder left by a stage that did not finish (a cut-off call) is renamed, not reused."""
    if (runs / name).exists():
        stem = runs / f"{name}.partial-{time.strftime('%Y%m%d-%H%M%S')}"
        dest, n = stem, 1
        while dest.exists():  # two in one second
            dest, n = stem.with_name(f"{stem.name}-{n}"), n + 1
        (runs / name).rename(dest)


def _evals(point_dir: Path) -> list[list[float]]:
    """[[env steps, success], ...] of a transfer point (its one task)."""
    return [[r["env_steps"], r["success"][0]] for r in read_jsonl(point_dir / "eval.jsonl")]


def points_where(summary: list[dict], **values) -> list[int]:
    """Indices of a sweep summary's points with these grid values (in the sweep's order: seed last)."""
    return [i for i, s in enumerate(summary) if all(s["point"].get(k) == v for k, v in values.items())]


def grid_alphas(fam_cfg, pre_over: dict, alpha3_arg: str | None) -> tuple[float, list[float]]:
    """(ours' α2, the α3 values) of the ours/noinference grid, taking `alpha2` / `alpha3` out of
    `pre_over` (--pre-set): they are grid axes there (noinference is α2 = 0), which `run_sweep`
    refuses as plain settings. Default: the family file's values."""
    alpha2 = float(pre_over.pop("alpha2")) if "alpha2" in pre_over else fam_cfg.alpha2
    if alpha2 <= 0:
        raise ValueError(f"ours' α2 must be > 0 (noinference is α2 = 0), got --pre-set alpha2={alpha2}")
    if "alpha3" in pre_over and alpha3_arg:
        raise ValueError("give α3 once: --alpha3 or --pre-set alpha3=..., not both")
    if "alpha3" in pre_over:
        return alpha2, [float(pre_over.pop("alpha3"))]
    try:
        return alpha2, [float(a) for a in alpha3_arg.split(",")] if alpha3_arg else [fam_cfg.alpha3]
    except ValueError:
        raise ValueError(f"--alpha3 takes comma-separated numbers, got {alpha3_arg!r}") from None


def main(argv=None) -> None:
    with StopFlag() as held:  # SIGINT/SIGTERM outside a sweep's chunks: held until the stage it lands in is recorded
        _run(argv, held)


def _run(argv, held: StopFlag) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--family", required=True, choices=("pointmass", "springwall", "lwall", "railpush"))
    p.add_argument("--out", required=True)
    p.add_argument("--runs", default=None, help="run folders (default <out>/runs)")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--alpha3", default=None,
                   help="comma-separated α3 values for the ours/noinference pretraining grid (default: the family "
                        "file's); the FIRST is the one taskid pretrains with and the transfers read, the others "
                        "are pretrained beside it for comparison")
    p.add_argument("--pre-set", nargs="*", default=[], help="key=value for every pretraining point")
    p.add_argument("--transfer-set", nargs="*", default=[], help="key=value for every transfer point")
    p.add_argument("--stages", default="pretrain,transfer",
                   help="pretrain (= pretrain-ours,pretrain-taskid), transfer; finished stages are kept")
    p.add_argument("--methods", default=",".join(METHODS), help="transfer methods to run")
    p.add_argument("--extend", action="store_true",
                   help="go on with a time-limited ours/noinference pretraining from its checkpoints (with --stages pretrain-ours), "
                        "and with a taskid pretraining behind it, to its env steps (with --stages pretrain-taskid)")
    p.add_argument("--cache", default=None,
                   help="persistent XLA compilation cache (default: $JAX_COMPILATION_CACHE_DIR, else <runs>/xla-cache; '' = off)")
    args = p.parse_args(argv)
    fam, out = args.family, Path(args.out)
    runs = Path(args.runs or out / "runs")
    runs.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",")]
    stages, methods = set(args.stages.split(",")), [m for m in args.methods.split(",") if m]
    if not stages <= {"pretrain", "pretrain-ours", "pretrain-taskid", "transfer"} or not set(methods) <= set(METHODS):
        p.error(f"--stages takes pretrain (= pretrain-ours,pretrain-taskid),transfer and --methods {','.join(METHODS)}")
    if "pretrain" in stages:
        stages |= {"pretrain-ours", "pretrain-taskid"}
    if args.cache is not None or not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", str(runs / "xla-cache") if args.cache is None else args.cache or None)
    pre_over, tr_over = parse_overrides(args.pre_set), parse_overrides(args.transfer_set)
    fam_cfg = from_dict(read_file(HERE / f"{fam}.yaml"))
    try:
        alpha2, alpha3s = grid_alphas(fam_cfg, pre_over, args.alpha3)
    except ValueError as e:
        p.error(str(e))
    logs, skills = out / f"{fam}-logs", out / "skills"
    path = out / "fig4-results.json"
    results = {"device": jax.devices()[0].device_kind, "jax": jax.__version__, "family": fam, "seeds": seeds,
               "alpha3": alpha3s, "pre_set": args.pre_set, "transfer_set": args.transfer_set, "wall_s": {}, "pretrain": {}, "transfer": {},
               "run_dirs": {}}
    if path.exists():  # resume: keep the finished stages of the same experiment
        old = json.loads(path.read_text())
        keys = ("family", "seeds", "alpha3")

        def setting(res: dict) -> dict:  # the experiment's identity: a call's budget settings may differ
            return {**{k: res.get(k) for k in keys}, "pre_set": {k: v for k, v in parse_overrides(res.get("pre_set") or []).items()
                                                                 if k not in RESUME_MAY_CHANGE}}
        if (was := setting(old)) != (now := setting(results)):
            differ = ", ".join(k for k in was if was[k] != now[k])
            p.error(f"{path} holds another experiment ({differ} differ; "
                    f"only {', '.join(sorted(RESUME_MAY_CHANGE))} may change between calls): give another --out")
        results = {"run_dirs": {}, **old, "device": results["device"], "jax": results["jax"], "transfer_set": args.transfer_set}
        was_tr, now_tr = parse_overrides(old.get("transfer_set") or []), dict(tr_over)
        if _without(was_tr, "time_limit_s") != _without(now_tr, "time_limit_s"):
            results["transfer"] = {}  # another transfer budget: the transfers run again
        elif was_tr.get("time_limit_s") != now_tr.get("time_limit_s"):  # another cap: only what the old one cut runs again
            if cut := [m for m, runs_of in results["transfer"].items() if any(r.get("time_limited") for r in runs_of)]:
                for m in cut:
                    del results["transfer"][m]
                print(f"another transfer time_limit_s: the transfers its old value cut run again: {', '.join(cut)}", flush=True)

    def finished(name: str) -> Path | None:
        """A finished pretraining stage's skills export (what transfer reads; it survives the run folders)."""
        return skills / name if name in results["pretrain"] and export.is_export(skills / name / "points" / "0") else None

    def record(name: str, run_dir: Path, t0: float, summary: list, before: float = 0.0) -> str:
        """Note a finished stage's wall time (`before`: of the calls it went on from) and run folder; its budget as printed."""
        results["wall_s"][name] = before + time.perf_counter() - t0
        results["run_dirs"][name] = str(run_dir.resolve().relative_to(runs.resolve()))
        limited = " (time limit)" if summary[0].get("time_limited") else ""
        return f"{name}: {results['wall_s'][name]:.0f}s, {summary[0].get('env_steps')} env steps a point{limited}"

    def stopped_early(summary: list) -> bool:
        """A pretraining that its time limit or a signal stopped short of total_env_steps (extendable)."""
        return bool(summary[0].get("time_limited") or summary[0].get("interrupted"))

    def save():
        write_json(path, results)

    def signalled(name: str, where: str) -> bool:
        """A signal held since the last stage (the sweeps hand theirs on): the call ends, saying where."""
        if held.signal is not None:
            print(f"{name}: a signal came; the call ends {where}", flush=True)
        return held.signal is not None

    # 1. pretraining: ours + noinference (x the α3 values) in one program (α2, α3 are traced), taskid in another
    pre = {}
    ours_pre, taskid_pre = f"{fam}-pre", f"{fam}-pre-taskid"
    # the transfers that extending a stage leaves at an older pretraining budget (taskid's too: ours leaves it behind)
    stale_after = {ours_pre: ("ours", "noinference", "taskid"), taskid_pre: ("taskid",)}

    def taskid_behind() -> bool:
        """taskid pretrained for fewer env steps than ours and noinference have now (ours extended since)."""
        done = results["pretrain"]
        return (taskid_pre in done and ours_pre in done
                and done[taskid_pre][0]["env_steps"] < done[ours_pre][0]["env_steps"])

    for stage, name, grid, settings in (("pretrain-ours", ours_pre, {"alpha2": [alpha2, 0.0], "alpha3": alpha3s, "seed": seeds}, {}),
                                        ("pretrain-taskid", taskid_pre, {"alpha3": alpha3s[:1], "seed": seeds},
                                         {"embedding": "taskid", "alpha2": alpha2})):
        extend = (args.extend and stage in stages and finished(name) is not None
                  and (stopped_early(results["pretrain"][name]) if stage == "pretrain-ours" else taskid_behind()))
        if not extend and (kept := finished(name)):
            pre[name] = kept
            print(f"{name}: kept from {kept}", flush=True)
            continue
        if stage not in stages:
            print(f"{name}: not run (--stages {args.stages}); no transfer from it", flush=True)
            continue
        if signalled(name, "before it"):
            return
        t0, before = time.perf_counter(), 0.0
        if extend:  # the budget settings of this call; the sweep's own settings are kept
            before, run_dir = results["wall_s"][name], runs / results["run_dirs"][name]
            changes = {k: v for k, v in pre_over.items() if k in RESUME_MAY_CHANGE}
            if stage == "pretrain-taskid":  # on to the env steps ours and noinference reached
                changes["total_env_steps"] = results["pretrain"][ours_pre][0]["env_steps"]
            if (adopted := _unrecorded(run_dir, results["pretrain"][name], changes.get("total_env_steps"))):
                summary, seconds = adopted
                before += seconds
                print(f"{name}: its sweep went on to {summary[0]['env_steps']} env steps a point in an earlier call "
                      f"that was stopped before recording it; taken as it is ({seconds:.0f} s of sweep, from its "
                      "files' times)", flush=True)
            else:
                run_dir, summary, _ = resume_sweep(run_dir, changes, verbose=False)
        else:
            over = {**pre_over, "run_name": name}
            first = results["pretrain"].get(ours_pre)
            if name != ours_pre and first and stopped_early(first):
                over["total_env_steps"] = first[0]["env_steps"]  # the budget ours and noinference reached
            _set_aside(runs, name)
            run_dir, summary, _ = run_sweep(_sweep_file(runs, name, f"{fam}.yaml", grid, **settings), verbose=False,
                                            run_dir=str(runs), overrides=over)
        if summary[0].get("interrupted") and stage != "pretrain-ours":
            again = "goes on with it from its checkpoints (--extend)" if extend else "runs it again"
            print(f"{name}: stopped by a signal; not kept (the next call {again})", flush=True)
            return
        done = record(name, run_dir, t0, summary, before)
        if extend:  # the new export replaces the one it went on from once it is complete
            if stale := [m for m in stale_after[name] if m in results["transfer"]]:
                for m in stale:
                    del results["transfer"][m]
                print(f"{name}: extended, so the transfers at the earlier pretraining budget are dropped: "
                      f"{', '.join(stale)}", flush=True)
            shutil.rmtree(skills / f"{name}.new", ignore_errors=True)  # left by an extend that died exporting
            new = export.export_skills(run_dir, skills / f"{name}.new")
            shutil.rmtree(skills / name)
            pre[name] = new.rename(skills / name)
        else:
            _set_aside(skills, name)
            pre[name] = export.export_skills(run_dir, skills / name)  # networks without replay: small, portable
        results["pretrain"][name] = summary
        for i in range(len(summary)):
            export.copy_logs(run_dir / "points" / str(i), logs, f"{name}-{i}-")
        save()
        print(f"{done}  " + "  ".join(f"{s['point']}: {s.get('success')}" for s in summary), flush=True)
        if summary[0].get("interrupted"):  # saved where it stopped: --extend goes on from there
            print(f"{name}: stopped by a signal; the next stage waits (--extend goes on with this one)", flush=True)
            return
        if signalled(name, "after recording it"):
            return

    # 2. transfer: the four methods at one budget, each a vmapped sweep over the seeds
    tcfg = from_dict(tr_over, from_dict(read_file(HERE / f"transfer-{fam}.yaml")))

    points = {"ours": (ours_pre, {"alpha2": alpha2}), "noinference": (ours_pre, {"alpha2": 0.0}),
              "taskid": (taskid_pre, {}), "scratch": (None, None)}
    for method in methods if "transfer" in stages else []:
        pre_name, values = points[method]
        idx = None if pre_name is None else points_where(results["pretrain"].get(pre_name, []), alpha3=alpha3s[0], **values)
        if idx is not None and pre_name in pre and len(idx) != len(seeds):
            raise SystemExit(f"{pre_name} holds {len(idx)} points with {values} and α3 = {alpha3s[0]}, not one a seed")
        if method in results["transfer"]:
            print(f"{fam}-transfer-{method}: kept", flush=True)
            continue
        if pre_name is not None and pre_name not in pre:
            print(f"{fam}-transfer-{method}: skipped, its pretraining {pre_name} has not run", flush=True)
            continue
        if pre_name == taskid_pre and taskid_behind():
            print(f"{fam}-transfer-{method}: skipped, {pre_name} has fewer env steps than {ours_pre} "
                  "(--extend with --stages pretrain-taskid takes it on to them)", flush=True)
            continue
        if signalled(f"{fam}-transfer-{method}", "before it"):
            return
        sweep_dir = pre.get(pre_name)
        t0 = time.perf_counter()
        ckpts = None if sweep_dir is None else [sweep_dir / "points" / str(i) for i in idx]
        name = f"{fam}-transfer-{method}"
        _set_aside(runs, name)
        run_dir, summary, _ = run_transfer_sweep(tcfg.replace(run_dir=str(runs), run_name=name), fam, method, ckpts,
                                                 seeds, verbose=False)
        if summary[0].get("interrupted"):
            print(f"{name}: stopped by a signal; not kept (the next call runs it again)", flush=True)
            return
        done = record(name, run_dir, t0, summary)
        results["transfer"][method] = [
            {"seed": s["point"]["seed"], "ckpt": s["point"]["ckpt"], "evals": _evals(run_dir / "points" / str(i)),
             "env_steps": s.get("env_steps"), **({"time_limited": True} if s.get("time_limited") else {})}
            for i, s in enumerate(summary)]
        for i in range(len(summary)):
            export.copy_logs(run_dir / "points" / str(i), logs, f"{name}-{i}-")
        save()
        print(f"{done}  final success " + " / ".join(f"{r['evals'][-1][1]:.2f}" for r in results["transfer"][method]), flush=True)
        if signalled(name, "after recording it"):
            return


if __name__ == "__main__":
    main()

"""The reproduction scripts' own measures (experiments/repro), against hand-computed values."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments" / "repro"))
import pointmass  # noqa: E402


def test_trajectory_spread_pooled_and_per_task_by_hand():
    # 4 trajectories of 2 steps; step 0: task 0 at (0, 0) and (2, 0), task 1 at (10, 0) and (10, 4);
    # step 1: all four at (1, 1), so every standard deviation there is 0 and the step mean halves.
    xy = np.array([[[0, 0], [1, 1]], [[2, 0], [1, 1]], [[10, 0], [1, 1]], [[10, 4], [1, 1]]], float)
    tasks = np.array([0, 0, 1, 1])
    pooled, per_task = pointmass.trajectory_spread(xy, tasks)
    # pooled at step 0: std of x over (0, 2, 10, 10) = sqrt(83 / 4), of y over (0, 0, 0, 4) = sqrt(3)
    assert pooled == pytest.approx((np.sqrt(83 / 4) + np.sqrt(3)) / 2 / 2, rel=1e-12)
    # task 0: x std 1, y std 0; task 1: x std 0, y std 2 (each then averaged over 2 coords, 2 steps)
    assert per_task == pytest.approx([0.25, 0.5], rel=1e-12)
    # one task's trajectories going to one place have no spread however far the other task's are
    same = np.repeat(xy[:1], 2, axis=0)
    _, per = pointmass.trajectory_spread(np.concatenate([same, xy[2:]]), tasks)
    assert per[0] == 0.0 and per[1] == pytest.approx(0.5)


def test_reached_goal_and_goal_counts_by_hand():
    """pointmass.reached_goal: the goal disc (radius 0.15 here) each trajectory's last position lies in, -1
    where none; goals.py's count of them, most episodes first."""
    import goals
    from types import SimpleNamespace

    env = SimpleNamespace(goals=np.array([[[0.0, 1.0], [1.0, 0.0], [0.0, -1.0], [-1.0, 0.0]]]), goal_radius=0.15)
    ends = np.array([[0.0, 0.9], [0.95, 0.05], [0.0, 0.0], [0.0, 0.84], [-1.0, 0.14], [-1.0, 0.16]])
    traj = np.stack([np.zeros_like(ends), ends], axis=1)  # [6, 2 steps, 2]: only the last step counts
    reached = pointmass.reached_goal(traj, env)
    assert reached.tolist() == [0, 1, -1, -1, 3, -1]  # 0.14 from goal 3 is in; 0.16 from goals 0 and 3 out
    assert goals.goal_counts(reached) == "3: goal 0 ×1, goal 1 ×1, goal 3 ×1"
    assert goals.goal_counts(np.array([3, 0, 3, 3, -1, 0])) == "2: goal 3 ×3, goal 0 ×2"
    assert goals.goal_counts(np.array([-1, -1])) == "0"


def test_curves_table_picks_the_first_record_at_or_after_each_step(tmp_path):
    import json

    import curves

    run = tmp_path / "a"
    run.mkdir()
    recs = [{"env_steps": 100, "updates": 0, "embedding/entropy": [1.0, 2.0], "embedding/kl": [[0.0, 0.5], [0.5, 0.0]]},
            {"env_steps": 200, "updates": 8, "embedding/entropy": [3.0, 4.0], "embedding/kl": [[0.0, 0.25], [0.25, 0.0]],
             "q/online": 1.5}]
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    rows = curves.table([run], ["embedding/entropy", "embedding/kl", "q/online"], [150, 200, 300]).splitlines()
    assert rows[2] == f"| {run} | 200 | 8 | 3 / 4 | 0.25 | 1.5 |"  # 150 -> the record at 200
    assert len(rows) == 4  # 300: past the last record, no row
    with pytest.raises(SystemExit, match="metrics.jsonl"):
        curves.table([tmp_path / "missing"], ["q/online"], [0])
    # what the plot draws: a task list's mean over the tasks with a value, KL(0 || 1), and learner
    # keys only from chunks that learned (ready_frac > 0); `return` from every chunk with an episode
    plotted = [{"env_steps": 100, "learner/ready_frac": 0.0, "return": [1.0, None], "q/online": 0.0,
                "embedding/kl": [[0.0, 0.5], [0.5, 0.0]]},
               {"env_steps": 200, "learner/ready_frac": 0.5, "return": [None, None], "q/online": 1.5,
                "embedding/kl": [[0.0, 0.25], [0.75, 0.0]]},
               {"env_steps": 300, "learner/ready_frac": 1.0, "return": [3.0, 4.0], "q/online": 2.5,
                "embedding/kl": [[0.0, 0.125], [0.5, 0.0]]}]
    for key, steps, values in (("return", [100, 300], [1.0, 3.5]), ("q/online", [200, 300], [1.5, 2.5]),
                               ("embedding/kl", [200, 300], [0.25, 0.125])):
        x, y = curves.curve(plotted, key)
        assert x.tolist() == steps and y.tolist() == values, key
    assert [len(v) for v in curves.curve(plotted, "learner/alpha3")] == [0, 0]  # a key no record has
    assert curves.plot([run], ["embedding/entropy", "q/online"], ["a"], tmp_path / "c.png").stat().st_size > 0
    # the window table: per task the mean and range of the chunks' values in (lo, lo + width]
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in plotted) + "\n")
    rows = curves.windows([run], "return", 200).splitlines()
    assert rows[2:] == [f"| {run} | 0–0 k | 1 (1–1) / — |", f"| {run} | 0–0 k | 3 (3–3) / 4 (4–4) |"]
    rows = curves.windows([run], "return", 1000).splitlines()
    assert rows[2:] == [f"| {run} | 0–1 k | 2 (1–3) / 4 (4–4) |"]


def test_fig4_picks_each_methods_points_from_the_alpha3_grid(tmp_path):
    import yaml

    import fig4
    from skill_mjx.sweep import load_sweep

    # the ours/noinference grid as fig4.py writes it, with an α3 axis; the points as the sweep expands them
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"base": str(fig4.HERE / "pointmass.yaml"),
                                    "grid": {"alpha2": [0.01, 0.0], "alpha3": [0.05, 0.001], "seed": [3, 4, 5]}}))
    _, points = load_sweep(path)
    summary = [{"point": p} for p in points]
    ours = fig4.points_where(summary, alpha2=0.01, alpha3=0.05)
    noinf = fig4.points_where(summary, alpha2=0.0, alpha3=0.05)
    assert [points[i]["seed"] for i in ours] == [3, 4, 5] == [points[i]["seed"] for i in noinf]
    assert all(points[i]["alpha2"] == 0.01 and points[i]["alpha3"] == 0.05 for i in ours)
    assert all(points[i]["alpha2"] == 0.0 and points[i]["alpha3"] == 0.05 for i in noinf)
    assert len(set(ours) | set(noinf)) == 6 and fig4.points_where(summary, alpha3=0.5) == []


def test_fig4_takes_the_grid_alphas_out_of_the_plain_settings():
    """α2 and α3 are axes of the ours/noinference grid: given as --pre-set they become the grid's
    values (ours' α2; noinference stays 0) and leave the plain settings (run_sweep refuses a plain
    setting of an axis); the family file's values are the default; bad input is named."""
    import fig4
    from skill_mjx.config import Config

    fam = Config(task="springwall-pretrain", alpha2=1e-5, alpha3=0.01)
    over = {"alpha2": "0.001", "num_envs": "128"}
    assert fig4.grid_alphas(fam, over, "0.01,0.0001") == (0.001, [0.01, 0.0001]) and over == {"num_envs": "128"}
    over = {"alpha3": "0.05"}
    assert fig4.grid_alphas(fam, over, None) == (1e-5, [0.05]) and over == {}
    assert fig4.grid_alphas(fam, {}, None) == (1e-5, [0.01])
    for over, arg, msg in (({"alpha2": "0"}, None, "ours' α2 must be > 0"), ({"alpha3": "0.1"}, "0.2", "give α3 once"),
                           ({}, "0.1,x", "comma-separated numbers")):
        with pytest.raises(ValueError, match=msg):
            fig4.grid_alphas(fam, dict(over), arg)


def test_scripted_plan_and_orientation_error_by_hand():
    import jax.numpy as jnp

    import scripted

    start, goal = jnp.array([0.4, 0.0, 0.025]), jnp.array([0.6, 0.0, 0.025])
    hold_z = 0.025 + scripted.GRIP_ABOVE_BLOCK
    carry_z = hold_z + scripted.CLEARANCE
    above, down, close, rise, carry, lower = scripted.PHASES
    for t, xyz, fingers in [
        (0, (0.4, 0.0, carry_z), -1.0),  # over the block, hand open
        (down - 1, (0.4, 0.0, hold_z), -1.0),  # down around it (the ramp ends 8 steps early)
        (close - 1, (0.4, 0.0, hold_z), 1.0),  # closed on it
        (rise, (0.4, 0.0, carry_z), 1.0),  # risen
        (rise + (carry - rise - 10) // 2, (0.5, 0.0, carry_z), 1.0),  # half-way to the goal
        (carry - 1, (0.6, 0.0, carry_z), 1.0),
        (199, (0.6, 0.0, hold_z), 1.0),  # set down on the goal, held
    ]:
        target, f = scripted.plan(jnp.int32(t), start, goal)
        np.testing.assert_allclose(np.asarray(target), xyz, atol=1e-6, err_msg=f"t={t}")
        assert float(f) == fingers, t
    # --reach / --grasp: over the block, down to it, then the hand held at the grasp point to the end,
    # open (reach) or closed from the "down" phase's end on, as the plan closes it (grasp)
    for t, xyz in [(0, (0.4, 0.0, carry_z)), (down - 1, (0.4, 0.0, hold_z)), (close, (0.4, 0.0, hold_z)),
                   (rise, (0.4, 0.0, hold_z)), (199, (0.4, 0.0, hold_z))]:
        for how, fingers in ((scripted.reach_plan, -1.0), (scripted.grasp_plan, -1.0 if t < down else 1.0)):
            target, f = how(jnp.int32(t), start, goal)
            np.testing.assert_allclose(np.asarray(target), xyz, atol=1e-6, err_msg=f"{how.__name__} t={t}")
            assert float(f) == fingers, (how.__name__, t)
    lift_goal = jnp.array([0.4, 0.0, 0.15])  # a lift: straight up, no clearance
    target, _ = scripted.plan(jnp.int32(rise), start, lift_goal)
    np.testing.assert_allclose(np.asarray(target), (0.4, 0.0, 0.15 + scripted.GRIP_ABOVE_BLOCK), atol=1e-6)
    # railpush's rail block (0.5, 0.04) on the floor, the table centred at (0.5, 0.2): taken 1.5 cm
    # towards -y, carried so that its centre comes to the goal; on the table, or without a table, no offset
    from skill_mjx.envs.arm_tasks import LWall, RailPush

    rail, on_table = jnp.array([0.5, 0.04, 0.025]), jnp.array([0.5, 0.27, 0.145])
    off = scripted.grasp_offset(RailPush, rail)
    np.testing.assert_allclose(np.asarray(off), (0.0, -scripted.TABLE_SIDE_OFFSET), atol=1e-7)
    np.testing.assert_allclose(np.asarray(scripted.grasp_offset(RailPush, on_table)), 0.0)
    np.testing.assert_allclose(np.asarray(scripted.grasp_offset(LWall, rail)), 0.0)
    centre = jnp.array([0.5, 0.2, 0.145])
    for t, xy in [(close - 1, (0.5, 0.025)), (carry - 1, (0.5, 0.185)), (199, (0.5, 0.185))]:
        target, _ = scripted.plan(jnp.int32(t), rail, centre, off)
        np.testing.assert_allclose(np.asarray(target[:2]), xy, atol=1e-6, err_msg=f"t={t}")
    # r rotated by theta about z from the reference: the error is -sin(theta) about z
    th = 0.3
    rz = jnp.array([[np.cos(th), -np.sin(th), 0.0], [np.sin(th), np.cos(th), 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(np.asarray(scripted.orientation_error(rz, jnp.eye(3))), (0, 0, -np.sin(th)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(scripted.orientation_error(rz, rz)), 0.0, atol=1e-7)


def test_pushgoal_table_before_and_after_the_fix(capsys):
    """pushgoal.py's table: the clipped draws put goals on the box's edge, nearer than 0.12 m and
    within the success radius; push_goal only where no candidate was inside (its fallback), and its
    at-rest return stays below the bound of a goal 0.12 m away."""
    import pushgoal

    pushgoal.main(["--samples", "20000", "--seed", "3"])
    out = capsys.readouterr().out.splitlines()
    rows = [line for line in out if line.startswith(("| clipped", "| in the box"))]
    assert len(rows) == 2
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    (clip_edge, clip_near, clip_solved), (box_edge, box_near, box_solved) = (
        [float(c[i].rstrip("%")) for i in (1, 2, 3)] for c in cells)
    assert clip_edge > 40 and clip_near > 15 and clip_solved > 2  # 59 / 28 / 5 % at 4 M samples
    assert box_edge < 0.1 and box_near <= box_edge and box_solved <= box_edge  # only a clipped fallback can be near
    box_return = float(cells[1][5].split()[0])
    assert 0 < box_return < 200 * (0.25 + 0.75 * (1 - np.tanh(0.12 / 0.1)))  # every goal at least 0.12 m away


def test_pushstats_distances_by_hand():
    """pushstats.stats on two hand-built episodes: block-goal distances at the start, end and
    closest, the hand-block distance at the end, the share ending ≥ 5 cm nearer, success, return, grasp steps."""
    import pushstats

    obs = np.zeros((2, 3, 34))
    obs[:, :, 31:34] = [0.5, 0.0, 0.025]  # the goal
    # episode 0: the block pushed from 0.26 m to 0.10 m away, passing 0.08 m; episode 1: not moved
    obs[0, :, 21:24] = [[0.24, 0.0, 0.025], [0.42, 0.0, 0.025], [0.40, 0.0, 0.025]]
    obs[1, :, 21:24] = [0.5, 0.26, 0.025]
    obs[:, -1, 18:21] = obs[:, -1, 21:24] + [0.0, 0.0, 0.03]  # the hand 3 cm above the block at the end
    reward = np.array([[1.0, 2.0], [0.5, 0.5]])
    success = np.array([[0.0, 1.0], [0.0, 0.0]])
    grasped = np.array([[1.0, 1.0], [0.0, 1.0]])  # two and one grasp steps
    s = pushstats.stats(obs, reward, success, grasped)
    assert s["grasp_steps"] == pytest.approx(1.5)
    assert s["start_m"] == pytest.approx(0.26) and s["end_m"] == pytest.approx((0.10 + 0.26) / 2)
    assert s["min_m"] == pytest.approx((0.08 + 0.26) / 2) and s["hand_block_end_m"] == pytest.approx(0.03)
    assert s["nearer_share"] == 0.5 and s["success_end"] == 0.5 and s["success_ever"] == 0.5
    assert s["return"] == pytest.approx((3.0 + 1.0) / 2)


def _stub_exports(fig4, monkeypatch):
    """fig4.py's skills export and log copies as stand-ins: an export is a folder with one point."""
    def fake_export(run_dir, dest):
        (dest / "points" / "0").mkdir(parents=True)
        (dest / "points" / "0" / "skills.json").write_text("{}")
        return dest

    monkeypatch.setattr(fig4.export, "export_skills", fake_export)
    monkeypatch.setattr(fig4.export, "copy_logs", lambda *a, **k: None)


def test_fig4_extend_resumes_a_time_limited_pretraining_and_adds_its_wall_time(tmp_path, monkeypatch):
    """fig4.py --extend: a pretrain-ours that time_limit_s stopped goes on through resume_sweep (with
    this call's budget settings only), its wall time added to the earlier calls'; without the time
    limit, or without --extend, the stage is kept. The sweeps and exports are stand-ins here (the resume
    itself: tests/test_pipeline.py)."""
    import json

    import fig4

    calls = []

    def fake_sweep(kind, limited):
        def run(path_or_dir, *a, **k):
            calls.append((kind, k.get("overrides") if kind == "new" else a[0]))
            d = tmp_path / "out" / "runs" / "pointmass-pre"
            (d / "points" / "0").mkdir(parents=True, exist_ok=True)
            return d, [{"point": {"alpha2": a2, "alpha3": 0.05, "seed": 0}, "env_steps": 100 * len(calls),
                        **({"time_limited": True} if limited else {})} for a2 in (0.01, 0.0)], None
        return run

    _stub_exports(fig4, monkeypatch)
    argv = ["--family", "pointmass", "--out", str(tmp_path / "out"), "--stages", "pretrain-ours", "--seeds", "0",
            "--cache", "", "--pre-set", "time_limit_s=5", "total_env_steps=1000"]
    monkeypatch.setattr(fig4, "run_sweep", fake_sweep("new", True))
    monkeypatch.setattr(fig4, "resume_sweep", fake_sweep("resume", True))
    fig4.main(argv)
    fig4.main(argv)  # no --extend: kept
    results = tmp_path / "out" / "fig4-results.json"
    res = json.loads(results.read_text())
    res["wall_s"]["pointmass-pre"] = 100.0  # as if the first call had taken 100 s
    results.write_text(json.dumps(res))
    fig4.main(argv + ["--extend"])
    assert [c[0] for c in calls] == ["new", "resume"]
    assert calls[1][1] == {"time_limit_s": "5", "total_env_steps": "1000"}  # the budget settings, nothing else
    res = json.loads(results.read_text())
    assert res["pretrain"]["pointmass-pre"][0]["env_steps"] == 200 and 100.0 <= res["wall_s"]["pointmass-pre"] < 110.0
    monkeypatch.setattr(fig4, "resume_sweep", fake_sweep("resume", False))
    fig4.main(argv + ["--extend"])  # reaches its budget: no longer time-limited
    fig4.main(argv + ["--extend"])  # nothing left to extend: kept
    assert [c[0] for c in calls] == ["new", "resume", "resume"]


def test_fig4_extend_takes_taskid_on_to_ours_env_steps_and_drops_stale_transfers(tmp_path, monkeypatch, capsys):
    """Once taskid has pretrained, --extend goes on with ours/noinference and drops the skill methods' transfers
    made at the earlier budget (scratch's kept); while taskid is behind, its transfer is skipped;
    --extend with --stages pretrain-taskid then resumes taskid with total_env_steps = the env steps ours
    reached, drops taskid's transfer, and its transfer runs again (stand-in sweeps, exports, transfers)."""
    import json

    import fig4

    calls, steps = [], {"pointmass-pre": 100}

    def fake_sweep(kind):
        def run(path_or_dir, *a, **k):
            name = k["overrides"]["run_name"] if kind == "new" else Path(path_or_dir).name
            changes = k["overrides"] if kind == "new" else a[0]
            calls.append((kind, name, dict(changes)))
            d = tmp_path / "out" / "runs" / name
            (d / "points" / "0").mkdir(parents=True, exist_ok=True)
            if name == "pointmass-pre":  # the time limit stops it: 100 env steps a call
                steps[name] += 100 * (kind == "resume")
                return d, [{"point": {"alpha2": a2, "alpha3": 0.05, "seed": 0}, "env_steps": steps[name],
                            "time_limited": True} for a2 in (0.01, 0.0)], None
            return d, [{"point": {"alpha3": 0.05, "seed": 0}, "env_steps": int(changes["total_env_steps"])}], None
        return run

    def fake_transfer(cfg, fam, method, ckpts, seeds, verbose):
        calls.append(("transfer", method, None))
        d = Path(cfg.run_dir) / cfg.run_name
        (d / "points" / "0").mkdir(parents=True, exist_ok=True)
        (d / "points" / "0" / "eval.jsonl").write_text('{"env_steps": 10, "success": [0.5]}\n')
        return d, [{"point": {"seed": 0, "ckpt": str(ckpts[0]) if ckpts else None}}], None

    _stub_exports(fig4, monkeypatch)
    monkeypatch.setattr(fig4, "run_sweep", fake_sweep("new"))
    monkeypatch.setattr(fig4, "resume_sweep", fake_sweep("resume"))
    monkeypatch.setattr(fig4, "run_transfer_sweep", fake_transfer)
    results = tmp_path / "out" / "fig4-results.json"
    base = ["--family", "pointmass", "--out", str(tmp_path / "out"), "--seeds", "0", "--cache", "",
            "--pre-set", "time_limit_s=5", "total_env_steps=1000", "--stages"]

    def edit(**transfer):
        res = json.loads(results.read_text())
        res["transfer"] = {m: [{"seed": 0, "ckpt": None, "evals": [[10, 1.0]]}] for m in transfer}
        results.write_text(json.dumps(res))

    fig4.main(base + ["pretrain"])  # ours stopped at 100 env steps, taskid then pretrained for them
    assert [c[:2] for c in calls] == [("new", "pointmass-pre"), ("new", "pointmass-pre-taskid")]
    edit(ours=1, taskid=1, scratch=1)
    fig4.main(base + ["pretrain-ours", "--extend"])
    assert calls[2][:2] == ("resume", "pointmass-pre") and len(calls) == 3  # taskid not in --stages: kept
    assert set(json.loads(results.read_text())["transfer"]) == {"scratch"}
    assert "extended, so the transfers at the earlier pretraining budget are dropped: ours, taskid" in capsys.readouterr().out
    edit(scratch=1)
    fig4.main(base + ["transfer", "--methods", "taskid"])
    assert len(calls) == 3 and "skipped, pointmass-pre-taskid has fewer env steps" in capsys.readouterr().out
    edit(taskid=1, scratch=1)
    fig4.main(base + ["pretrain-taskid", "--extend"])
    assert calls[3] == ("resume", "pointmass-pre-taskid", {"time_limit_s": "5", "total_env_steps": 200})
    res = json.loads(results.read_text())
    assert res["pretrain"]["pointmass-pre-taskid"][0]["env_steps"] == 200 and set(res["transfer"]) == {"scratch"}
    fig4.main(base + ["transfer", "--methods", "taskid"])
    assert calls[4][:2] == ("transfer", "taskid") and set(json.loads(results.read_text())["transfer"]) == {"scratch", "taskid"}


def test_fig4_extend_takes_a_taskid_sweep_that_ended_but_a_signal_kept_from_being_recorded(tmp_path, monkeypatch, capsys):
    """A signal that lands after taskid's sweep ended (its points.json written) but before fig4.py recorded it:
    the next --extend takes the sweep as it is, with no resume, and adds its seconds from its files' times;
    a summary short of the target that a signal stopped is not taken (stand-in sweeps and exports)."""
    import json
    import os
    import time

    import fig4

    calls, steps = [], {"pointmass-pre": 100}

    def fake_sweep(kind):
        def run(path_or_dir, *a, **k):
            name = k["overrides"]["run_name"] if kind == "new" else Path(path_or_dir).name
            changes = k["overrides"] if kind == "new" else a[0]
            calls.append((kind, name))
            d = tmp_path / "out" / "runs" / name
            (d / "points" / "0").mkdir(parents=True, exist_ok=True)
            if name == "pointmass-pre":
                steps[name] += 100 * (kind == "resume")
                return d, [{"point": {"alpha2": a2, "alpha3": 0.05, "seed": 0}, "env_steps": steps[name],
                            "time_limited": True} for a2 in (0.01, 0.0)], None
            return d, [{"point": {"alpha3": 0.05, "seed": 0}, "env_steps": int(changes["total_env_steps"])}], None
        return run

    _stub_exports(fig4, monkeypatch)
    monkeypatch.setattr(fig4, "run_sweep", fake_sweep("new"))
    monkeypatch.setattr(fig4, "resume_sweep", fake_sweep("resume"))
    results = tmp_path / "out" / "fig4-results.json"
    base = ["--family", "pointmass", "--out", str(tmp_path / "out"), "--seeds", "0", "--cache", "",
            "--pre-set", "time_limit_s=5", "total_env_steps=1000", "--stages"]
    fig4.main(base + ["pretrain"])
    fig4.main(base + ["pretrain-ours", "--extend"])  # ours on to 200; taskid at 100
    taskid = tmp_path / "out" / "runs" / "pointmass-pre-taskid"
    point = {"point": {"alpha3": 0.05, "seed": 0}, "env_steps": 200}
    (taskid / "config.yaml").write_text("total_env_steps: 200\n")  # the resume of the stopped call
    (taskid / "points.json").write_text(json.dumps([point]))  # its sweep ended at 200
    now = time.time()
    os.utime(taskid / "config.yaml", (now - 30.0, now - 30.0))
    os.utime(taskid / "points.json", (now, now))
    before = json.loads(results.read_text())["wall_s"]["pointmass-pre-taskid"]
    capsys.readouterr()
    fig4.main(base + ["pretrain-taskid", "--extend"])
    assert calls == [("new", "pointmass-pre"), ("new", "pointmass-pre-taskid"), ("resume", "pointmass-pre")]
    res = json.loads(results.read_text())
    assert res["pretrain"]["pointmass-pre-taskid"][0]["env_steps"] == 200
    assert before + 30.0 <= res["wall_s"]["pointmass-pre-taskid"] < before + 40.0
    assert "its sweep went on to 200 env steps a point in an earlier call that was stopped" in capsys.readouterr().out
    recorded = [{**point, "env_steps": 100}]
    (taskid / "points.json").write_text(json.dumps([{**point, "env_steps": 150, "interrupted": True}]))
    assert fig4._unrecorded(taskid, recorded, 200) is None  # stopped short: resuming goes on with it
    assert fig4._unrecorded(taskid, [point], 200) is None  # nothing past what is recorded
    (taskid / "points.json").write_text(json.dumps([point]))
    assert fig4._unrecorded(taskid, recorded, 200)[0] == [point]


def test_fig4_another_transfer_time_limit_reruns_only_the_transfers_it_cut(tmp_path, monkeypatch, capsys):
    """The transfers' time_limit_s is a cap: a later call with another value keeps the transfers that reached their
    budget and runs again those the old cap stopped (session 45: scratch's at TR_S=150); any other --transfer-set
    change runs every transfer again (stand-in sweeps, exports and transfers)."""
    import json

    import fig4

    calls = []

    def fake_sweep(path_or_dir, *a, **k):
        name = k["overrides"]["run_name"]
        d = tmp_path / "out" / "runs" / name
        (d / "points" / "0").mkdir(parents=True, exist_ok=True)
        grid = {"alpha2": 0.01} if name == "pointmass-pre" else {}
        return d, [{"point": {**grid, "alpha3": 0.05, "seed": 0}, "env_steps": 100}] * (2 if grid else 1), None

    def fake_transfer(cfg, fam, method, ckpts, seeds, verbose):
        calls.append((method, cfg.time_limit_s, cfg.total_env_steps))
        d = Path(cfg.run_dir) / cfg.run_name
        (d / "points" / "0").mkdir(parents=True, exist_ok=True)
        (d / "points" / "0" / "eval.jsonl").write_text('{"env_steps": 10, "success": [0.0]}\n')
        cut = method == "scratch" and cfg.time_limit_s < 100
        return d, [{"point": {"seed": 0, "ckpt": None}, "env_steps": 50 if cut else 80,
                    **({"time_limited": True} if cut else {})}], None

    _stub_exports(fig4, monkeypatch)
    monkeypatch.setattr(fig4, "run_sweep", fake_sweep)
    monkeypatch.setattr(fig4, "run_transfer_sweep", fake_transfer)
    monkeypatch.setattr(fig4, "points_where", lambda summary, **values: [0])
    base = ["--family", "pointmass", "--out", str(tmp_path / "out"), "--seeds", "0", "--cache", "",
            "--pre-set", "total_env_steps=100", "--methods", "ours,scratch", "--transfer-set", "total_env_steps=80"]
    results = tmp_path / "out" / "fig4-results.json"
    fig4.main(base + ["time_limit_s=50"])
    assert [c[0] for c in calls] == ["ours", "scratch"]
    res = json.loads(results.read_text())["transfer"]
    assert res["scratch"][0]["time_limited"] and res["scratch"][0]["env_steps"] == 50 and "time_limited" not in res["ours"][0]
    capsys.readouterr()
    fig4.main(base + ["time_limit_s=400"])  # a larger cap: scratch again, ours kept
    assert calls[2:] == [("scratch", 400.0, 80)]
    assert "the transfers its old value cut run again: scratch" in capsys.readouterr().out
    assert json.loads(results.read_text())["transfer"]["scratch"][0]["env_steps"] == 80
    fig4.main(base[:-1] + ["total_env_steps=160", "time_limit_s=400"])  # another budget: every transfer again
    assert [c[0] for c in calls[3:]] == ["ours", "scratch"]

def test_fig4_a_later_call_may_change_only_the_budget_settings(tmp_path, monkeypatch, capsys):
    """The calls of one fig4.py experiment (the same --out) may give another time_limit_s or
    total_env_steps (each device call's budget); any other --pre-set change is another experiment,
    refused with an error that names what differs (stand-in sweeps and exports)."""
    import fig4

    def fake_sweep(path_or_dir, *a, **k):
        d = tmp_path / "out" / "runs" / "pointmass-pre"
        (d / "points" / "0").mkdir(parents=True, exist_ok=True)
        return d, [{"point": {"alpha2": a2, "alpha3": 0.05, "seed": 0}, "env_steps": 100, "time_limited": True}
                   for a2 in (0.01, 0.0)], None

    _stub_exports(fig4, monkeypatch)
    monkeypatch.setattr(fig4, "run_sweep", fake_sweep)
    monkeypatch.setattr(fig4, "resume_sweep", fake_sweep)
    argv = ["--family", "pointmass", "--out", str(tmp_path / "out"), "--stages", "pretrain-ours", "--seeds", "0",
            "--cache", "", "--extend", "--pre-set"]
    fig4.main(argv + ["time_limit_s=5", "total_env_steps=1000", "num_envs=8"])
    fig4.main(argv + ["time_limit_s=7", "total_env_steps=2000", "num_envs=8"])  # the budget: accepted
    capsys.readouterr()
    with pytest.raises(SystemExit):
        fig4.main(argv + ["time_limit_s=7", "num_envs=16"])
    err = capsys.readouterr().err
    assert "holds another experiment (pre_set differ" in err and "time_limit_s" in err


def test_fig4_a_signal_stop_keeps_a_pretraining_to_extend_and_drops_a_taskid_stage(tmp_path, monkeypatch, capsys):
    """A sweep that SIGINT/SIGTERM stopped (summary marked interrupted): fig4.py keeps an ours/noinference
    pretraining there, ends the call before the next stage, and --extend goes on with it; a taskid
    stage so stopped is not kept, and the next call runs it again (stand-in sweeps and exports)."""
    import json

    import fig4

    calls = []

    def fake_sweep(kind, interrupted):
        def run(path_or_dir, *a, **k):
            name = k["overrides"]["run_name"] if kind == "new" else Path(path_or_dir).name
            calls.append((kind, name))
            d = tmp_path / "out" / "runs" / name
            (d / "points" / "0").mkdir(parents=True, exist_ok=True)
            return d, [{"point": {"alpha2": a2, "alpha3": 0.05, "seed": 0}, "env_steps": 100,
                        **({"interrupted": True} if interrupted else {})} for a2 in (0.01, 0.0)], None
        return run

    _stub_exports(fig4, monkeypatch)
    argv = ["--family", "pointmass", "--out", str(tmp_path / "out"), "--stages", "pretrain", "--seeds", "0",
            "--cache", "", "--pre-set", "total_env_steps=1000"]
    results = tmp_path / "out" / "fig4-results.json"
    monkeypatch.setattr(fig4, "run_sweep", fake_sweep("new", True))
    monkeypatch.setattr(fig4, "resume_sweep", fake_sweep("resume", False))
    fig4.main(argv)
    assert calls == [("new", "pointmass-pre")]  # stopped: taskid waits
    assert list(json.loads(results.read_text())["pretrain"]) == ["pointmass-pre"]
    assert "stopped by a signal; the next stage waits" in capsys.readouterr().out
    fig4.main(argv + ["--extend"])  # goes on with it (to the end here), then taskid, which a signal stops
    assert calls[1:] == [("resume", "pointmass-pre"), ("new", "pointmass-pre-taskid")]
    assert list(json.loads(results.read_text())["pretrain"]) == ["pointmass-pre"]  # the stopped taskid not kept
    assert "pointmass-pre-taskid: stopped by a signal; not kept" in capsys.readouterr().out
    monkeypatch.setattr(fig4, "run_sweep", fake_sweep("new", False))
    fig4.main(argv)
    assert calls[3:] == [("new", "pointmass-pre-taskid")]  # runs again; the first stage kept
    assert list(json.loads(results.read_text())["pretrain"]) == ["pointmass-pre", "pointmass-pre-taskid"]


def test_fig4_a_signal_after_a_sweep_ended_records_its_stage_then_ends_the_call(tmp_path, monkeypatch, capsys):
    """A signal that lands once a sweep's chunks are done (session 45: just after taskid's sweep returned,
    which lost its record) is held: the stage it lands in is recorded and exported, and the call ends before the
    next one; the next call keeps it and goes on (stand-in sweeps that signal this process as they return)."""
    import json
    import os
    import signal

    import fig4

    calls = []

    def fake_sweep(path_or_dir, *a, **k):
        name = k["overrides"]["run_name"]
        calls.append(name)
        d = tmp_path / "out" / "runs" / name
        (d / "points" / "0").mkdir(parents=True, exist_ok=True)
        os.kill(os.getpid(), signal.SIGINT)  # after the sweep's own flag: the final evaluation, points.json
        grid = {"alpha2": 0.01} if name == "pointmass-pre" else {}
        return d, [{"point": {**grid, "alpha3": 0.05, "seed": 0}, "env_steps": 100}], None

    _stub_exports(fig4, monkeypatch)
    monkeypatch.setattr(fig4, "run_sweep", fake_sweep)
    argv = ["--family", "pointmass", "--out", str(tmp_path / "out"), "--stages", "pretrain", "--seeds", "0",
            "--cache", "", "--pre-set", "total_env_steps=100"]
    results = tmp_path / "out" / "fig4-results.json"
    before = signal.getsignal(signal.SIGINT)
    fig4.main(argv)
    assert calls == ["pointmass-pre"] and list(json.loads(results.read_text())["pretrain"]) == ["pointmass-pre"]
    assert "pointmass-pre: a signal came; the call ends after recording it" in capsys.readouterr().out
    assert signal.getsignal(signal.SIGINT) is before
    fig4.main(argv)
    assert calls == ["pointmass-pre", "pointmass-pre-taskid"]
    assert list(json.loads(results.read_text())["pretrain"]) == ["pointmass-pre", "pointmass-pre-taskid"]

def test_qbias_discounted_returns_and_bias_by_hand():
    """qbias.discounted_returns against hand sums (γ = 0.5, a terminal cutting one episode) and
    bias_stats' mean difference, standard error and relative bias on two hand-built episodes."""
    import qbias

    r = np.array([[1.0, 2.0, 4.0], [1.0, 1.0, 1.0]])
    live = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]])  # episode 1 ended at its 2nd step
    g = qbias.discounted_returns(r, 0.5, live)
    np.testing.assert_allclose(g, [[1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4.0], [1 + 0.5 * 1, 1.0, 0.0]])
    s = qbias.bias_stats(np.array([5.0, 3.0]), np.array([3.0, 2.0]))
    assert s["q"] == 4.0 and s["g"] == 2.5 and s["bias"] == 1.5
    assert s["bias_se"] == pytest.approx(np.std([2.0, 1.0], ddof=1) / np.sqrt(2)) and s["rel"] == pytest.approx(0.6)


def test_qbias_splits_g_into_its_terms_and_counts_the_inference_term_within_the_episode():
    """qbias.bias_table on two hand-built 3-step rollouts (γ = 0.5, episode length 2): G's three parts
    are the discounted sums of r, α2 log q and −α3 log π and add up to G; G_L drops the inference
    term of step 2 (past the episode, where the learner never trained); the lowest episode's G."""
    import qbias

    q = np.array([[10.0, 0.0, 0.0], [6.0, 0.0, 0.0]])
    r = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    inf = np.array([[-1.0, -1.0, -100.0], [0.0, 0.0, -4.0]])  # a far-off log q past the episode
    ent = np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]])
    live = np.ones((2, 3))
    out = qbias.bias_table(q, (r, inf, ent), live, 0.5, [0], episode_length=2)["0"]
    w = np.array([1.0, 0.5, 0.25])  # γ^k
    g = [(r[i] + inf[i] + ent[i]) @ w for i in range(2)]
    assert out["g_reward"] == pytest.approx(np.mean([r[i] @ w for i in range(2)]))  # (1.75 + 3.5) / 2
    assert out["g_inference"] == pytest.approx(np.mean([inf[i] @ w for i in range(2)]))  # (−26.5 − 1) / 2
    assert out["g_entropy"] == pytest.approx(0.4375)
    assert out["g"] == pytest.approx(np.mean(g)) == pytest.approx(out["g_reward"] + out["g_inference"] + out["g_entropy"])
    assert out["g_min"] == pytest.approx(min(g)) == pytest.approx(1.75 - 26.5 + 0.875)
    g_ep = [g[0] + 100 * 0.25, g[1] + 4 * 0.25]  # step 2's inference term left out
    assert out["g_episode"] == pytest.approx(np.mean(g_ep))
    assert out["bias_episode"] == pytest.approx(np.mean([10 - g_ep[0], 6 - g_ep[1]]))
    assert out["bias_episode_se"] == pytest.approx(np.std([10 - g_ep[0], 6 - g_ep[1]], ddof=1) / np.sqrt(2))
    assert out["tail"] == pytest.approx(0.5 ** 3 * 10)
    blocks = qbias.log_q_blocks(inf * 0.01, 0.01, 2)  # α2 = 0.01: log q back from α2 log q
    assert [b["steps"] for b in blocks] == [[0, 1], [2, 2]]
    assert blocks[0]["mean"] == pytest.approx(-0.5) and blocks[0]["median"] == pytest.approx(-0.5) and blocks[0]["min"] == pytest.approx(-1.0)
    assert blocks[1]["mean"] == pytest.approx(-52.0) and blocks[1]["min"] == pytest.approx(-100.0)

def test_qbias_reads_the_tuned_alpha3_from_the_log(tmp_path):
    """qbias.alpha3_in_effect: the config's α3 when fixed; under the tuned α3 the last logged
    learner/alpha3 (the export's metrics.jsonl), and a named refusal when none is logged."""
    import json
    import types

    import qbias

    fixed = types.SimpleNamespace(config=types.SimpleNamespace(alpha3=0.01, lr_alpha3=0.0))
    tuned = types.SimpleNamespace(config=types.SimpleNamespace(alpha3=0.01, lr_alpha3=0.001))
    assert qbias.alpha3_in_effect(fixed, tmp_path) == 0.01
    with pytest.raises(SystemExit, match="logs no learner/alpha3"):
        qbias.alpha3_in_effect(tuned, tmp_path)
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in (
        {"env_steps": 1, "learner/alpha3": 0.02}, {"env_steps": 2, "learner/alpha3": 0.05}, {"env_steps": 3})))
    assert qbias.alpha3_in_effect(tuned, tmp_path) == 0.05


def test_qbias_segments_are_the_learners_segments():
    """qbias's rolling inference segments of an episode from its reset equal `losses.segments` of a
    replay window holding that episode after H rows of an earlier one (padded with the reset state)."""
    import jax.numpy as jnp

    import qbias
    from skill_mjx.losses import segments

    H, N = 3, 6
    x = jnp.arange(N * 2, dtype=jnp.float32).reshape(N, 2) + 1.0  # the episode's states s_0..s_5
    window = jnp.concatenate([-jnp.ones((H, 2)), x])  # H rows of the episode before, then this one
    ep_step = jnp.concatenate([jnp.arange(40, 40 + H), jnp.arange(N)])
    np.testing.assert_array_equal(qbias.rolling_segments(x, H), segments(window, ep_step, H, N))
    np.testing.assert_array_equal(qbias.rolling_segments(x, H)[1], [x[0], x[0], x[0], x[1]])  # by hand


def test_evalstats_window_means_max_and_nonzero_by_hand():
    """evalstats.stats on two points' hand-made evaluations: per-window means over points, the largest
    evaluation with its point and step, the nonzero count."""
    import evalstats

    a = [{"env_steps": 500, "success": [0.0, 0.5]}, {"env_steps": 1500, "success": [0.25, 0.0]}]
    b = [{"env_steps": 900, "success": [0.5, 0.0]}, {"env_steps": 1900, "success": [0.0, 0.0]}]
    s0, s1 = evalstats.stats([a, b], window=1000)
    assert s0["window_means"] == {0: 0.25, 1000: 0.125} and s0["max"] == (0.5, 1, 900)
    assert (s0["nonzero"], s0["evaluations"]) == (2, 4) and (s1["nonzero"], s1["max"]) == (1, (0.5, 0, 500))


def test_embedding_table_per_dimension_kl_and_std_bounds():
    """embedding.py: the per-dimension KL of two diagonal Gaussians by hand and summed against distrax's
    KL (embeddings.Gaussian.kl); log stds at the bounds marked (the shared ones, and a run's own cap); a
    Bernoulli's bit probabilities."""
    import embedding
    import jax.numpy as jnp

    from skill_mjx.embeddings import LOG_STD_MAX, LOG_STD_MIN, Gaussian, RelaxedBernoulli

    # one dimension by hand: KL(N(0, 1) ‖ N(1, e^2)) = 1 + (1 + 1) / (2 e^2) − 1/2
    assert embedding.gaussian_kl_per_dim([0.0], [0.0], [1.0], [1.0])[0] == pytest.approx(0.5 + np.exp(-2.0))
    mean = jnp.array([[0.3, -1.0, 10.5], [2.0, 4.0, 9.5]])
    log_std = jnp.array([[LOG_STD_MAX, LOG_STD_MAX, LOG_STD_MIN], [LOG_STD_MAX, 0.5, LOG_STD_MIN]])
    d = embedding.describe(Gaussian(mean, log_std), ["a", "b"])
    assert d["tasks"]["a"]["at_bound"] == ["max", "max", "min"] and d["tasks"]["b"]["at_bound"] == ["max", "", "min"]
    ref = float(Gaussian(mean[0], log_std[0]).kl(Gaussian(mean[1], log_std[1])))
    assert sum(d["kl_dims"]) == pytest.approx(ref, rel=1e-5)
    assert d["kl_dims"][2] == pytest.approx(0.5 * np.exp(10.0), rel=1e-6)  # the thin dimension carries it: Δ = 1, σ = e^-5
    # a run's own cap (embedding_log_std_max 0): a log std of 0 is at its upper bound, the shared one's 2 is not
    capped = embedding.describe(Gaussian(mean[:1], jnp.array([[0.0, -0.5, LOG_STD_MIN]])), ["a"], upper=0.0)
    assert capped["tasks"]["a"]["at_bound"] == ["max", "", "min"] and capped["log_std_max"] == 0.0
    b = embedding.describe(RelaxedBernoulli(jnp.array([[0.0, np.log(3.0)]])), ["a"])
    assert b["tasks"]["a"]["p"] == pytest.approx([0.5, 0.75])


def test_zread_action_and_end_spreads_by_hand():
    """zread.action_spread on means built so each number is known: 2 states, 4 z samples (tasks 0, 0, 1, 1),
    1 action dim; and end_spread on 2 z × 2 episodes."""
    import zread

    # task 0's samples move the mean by ±1 around 2 (std 1), task 1's by ±3 around −2 (std 3); σ = e^0 = 1
    mean = np.array([[[1.0], [3.0], [-5.0], [1.0]], [[1.0], [3.0], [-5.0], [1.0]]])
    log_std = np.zeros_like(mean)
    s0 = zread.action_spread(mean, log_std, np.array([0, 0, 1, 1]), 0)
    assert s0["within"] == pytest.approx(1.0) and s0["noise"] == pytest.approx(1.0)
    assert s0["across"] == {1: pytest.approx(4.0)} and s0["across_over_noise"][1] == pytest.approx(4.0)
    s1 = zread.action_spread(mean, np.full_like(mean, np.log(2.0)), np.array([0, 0, 1, 1]), 1)
    assert s1["within"] == pytest.approx(3.0) and s1["within_over_noise"] == pytest.approx(1.5)
    assert s1["across_over_noise"][0] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="no z sample of task 2"):
        zread.action_spread(mean, log_std, np.array([0, 0, 1, 1]), 2)
    # z 0 ends at 0 ± 1, z 1 at 4 ± 1 (one dim): per-z means 0 and 4 (unbiased std √8), within-z variance 2
    end = np.array([[[-1.0], [1.0]], [[3.0], [5.0]]])
    assert zread.end_spread(end) == (pytest.approx(np.sqrt(8.0)), pytest.approx(np.sqrt(2.0)))
    # no effect of z: many z draws of the same spread, between² → within² / E
    rng = np.random.default_rng(0)
    between, within = zread.end_spread(rng.normal(size=(4000, 4, 3)))
    assert between == pytest.approx(within / 2.0, rel=0.03) and within == pytest.approx(1.0, rel=0.02)


def test_per_task_table_prints_rows_header_and_writes_json(tmp_path, capsys):
    """report.per_task_table: a row per run and task (the point's settings read from point.json), the header
    with a separator of as many cells, and the JSON of every run's numbers."""
    import json

    import report

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "point.json").write_text(json.dumps({"seed": 3}))
    out = tmp_path / "r.json"
    assert report.per_task_table([a, b], lambda run: {"t0": {"x": len(run.name)}, "t1": {"x": 7}},
                                 lambda run, point, task, s: f"| {run.name} | {point} | {task} | {s['x']} |",
                                 "| run | point | task | x |", str(out)) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[4:6] == ["| run | point | task | x |", "| --- | --- | --- | --- |"]
    assert lines[6:] == ["| a | {'seed': 3} | t0 | 1 |", "| a | {'seed': 3} | t1 | 7 |", "| b | {} | t0 | 1 |",
                         "| b | {} | t1 | 7 |"]
    assert json.loads(out.read_text()) == {str(a): {"t0": {"x": 1}, "t1": {"x": 7}}, str(b): {"t0": {"x": 1}, "t1": {"x": 7}}}

"""Figures from run folders (skill_mjx.plots): files written, and the data behind them."""

import json

import matplotlib.image as mpimg
import numpy as np
import pytest

from skill_mjx import plots
from skill_mjx.config import Config, from_dict, parse_overrides
from skill_mjx.metrics import MetricsWriter, read_jsonl
from skill_mjx.train import train, write_run_config

TINY = ["num_envs=4", "batch_size=8", "seq_len=4", "history=2", "chunk_iters=25", "learning_starts=40",
        "replay_capacity=2000", "policy_hidden=[32,32]", "q_hidden=[32,32]", "inference_hidden=[32,32]",
        "eval_episodes=1", "eval_samples=2", "eval_every=200", "total_env_steps=400"]
FIGURES = ("curves.png", "kl.png", "trajectories.png", "inference_error.png")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny two-task point-mass pretraining run (4 chunks, 2 evaluations, one checkpoint)."""
    root = tmp_path_factory.mktemp("plotruns")
    cfg = from_dict({**parse_overrides(TINY), "run_dir": str(root), "run_name": "tiny"}, Config(task="pointmass-leftright"))
    return train(cfg, verbose=False).run_dir


@pytest.fixture(scope="module")
def plotted(run):
    """The CLI entry point on the run, default output folder (run/plots)."""
    assert plots.main(["--run", str(run), "--samples", "2"]) == 0
    return run / "plots"


def _valid_png(path):
    assert path.is_file() and path.stat().st_size > 0, path
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 0 and img.shape[1] > 0


def test_every_figure_is_written(plotted):
    for name in FIGURES:
        _valid_png(plotted / name)


def test_kl_series_is_metrics_kl(run):
    records = read_jsonl(run / "metrics.jsonl")
    steps, kl = plots.kl_series(records, ref=0)
    assert steps.tolist() == [r["env_steps"] for r in records]
    np.testing.assert_array_equal(kl, np.asarray([r["embedding/kl"][0] for r in records]))
    assert kl.shape == (len(records), 2)
    _, kl1 = plots.kl_series(records, ref=1)
    np.testing.assert_array_equal(kl1[:, 0], [r["embedding/kl"][1][0] for r in records])


def test_series_maps_missing_episodes_to_nan():
    recs = [{"env_steps": 100, "return": [None, 1.0]}, {"env_steps": 200, "return": [2.0, 3.0]}, {"env_steps": 300}]
    steps, vals = plots.series(recs, "return")
    assert steps.tolist() == [100, 200]
    assert np.isnan(vals[0, 0]) and vals[0, 1] == 1.0 and vals[1].tolist() == [2.0, 3.0]


def test_inference_error_one_finite_value_per_step(run):
    nets, params, norm, cfg, env = plots.load_run(run)
    L = env.episode_length
    data = plots.sample_rollouts(nets, params, norm, env, L, samples=2, seed=3)
    n = 2 * env.num_tasks
    assert data["obs"].shape == (n, L + 1, env.obs_size) and data["action"].shape == (n, L, env.action_size)
    assert data["task"].tolist() == [0, 0, 1, 1]
    err = plots.inference_error(nets, params, norm, data["obs"], data["action"], data["z"])
    assert err.shape == (n, L)
    assert np.all(np.isfinite(err)) and np.all(err >= 0)
    # step t = 1 with H = 2: the segment is [s_0, s_0, s_1] (padded with the first state), as in training
    i, t = 1, 1
    seg = norm.normalize(data["obs"][i, [0, 0, 1]])[None]
    guess = plots._point_estimate(nets.infer(params.inference, seg, data["action"][i, t][None]))
    np.testing.assert_allclose(err[i, t], np.mean(np.abs(np.asarray(guess)[0] - data["z"][i])), rtol=1e-5, atol=1e-6)


def _fake_transfer_run(root, name, method, seed, offset):
    """A transfer run folder with metrics/eval files only (no checkpoint needed for curves)."""
    d = root / name
    d.mkdir(parents=True)
    write_run_config(d, Config(task="pointmass-sequence", embedding="none", seed=seed))
    (d / "transfer.json").write_text(json.dumps({"family": "pointmass", "method": method, "ckpt": None}))
    m, e = MetricsWriter(d), MetricsWriter(d, "eval")
    for k in range(1, 5):
        m.write({"env_steps": 100 * k, "return": [None if k == 1 else offset + k], "success": [0.5]})
        e.write({"env_steps": 100 * k, "success": [min(1.0, 0.1 * k + offset)], "return": [float(k)]})
    return d


def test_transfer_runs_curves_and_method_comparison(tmp_path):
    root = tmp_path / "transfer"
    for method, seed, off in [("ours", 0, 0.0), ("ours", 1, 0.5), ("scratch", 0, 0.2)]:
        _fake_transfer_run(root, f"{method}-{seed}", method, seed, off)
    assert plots.plot_run(root / "ours-0", tmp_path / "single") == [tmp_path / "single" / "curves.png"]
    written = plots.make_plots([root], out=tmp_path / "out")
    assert tmp_path / "out" / "methods.png" in written
    for name in ("ours-0", "ours-1", "scratch-0"):
        _valid_png(tmp_path / "out" / name / "curves.png")
    _valid_png(tmp_path / "out" / "methods.png")
    # seeds of one method: mean and min-max band
    curves = [plots.series(read_jsonl(root / f"ours-{s}" / "eval.jsonl"), "success") for s in (0, 1)]
    steps, mean, lo, hi = plots.aggregate([(s, v[:, 0]) for s, v in curves])
    np.testing.assert_allclose(lo, [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(hi, [0.6, 0.7, 0.8, 0.9])
    np.testing.assert_allclose(mean, (lo + hi) / 2)
    assert plots.method_label(root / "scratch-0") == "scratch"


def test_kl_figure_skipped_for_one_task(tmp_path, capsys):
    recs = [{"env_steps": 100, "embedding/kl": [[0.0]]}]
    assert plots.plot_kl(recs, tmp_path, ("only",)) is None
    assert "no KL figure" in capsys.readouterr().out


def test_torn_last_line_of_a_live_run_is_dropped(tmp_path):
    (tmp_path / "metrics.jsonl").write_text('{"env_steps": 100, "return": [1.0]}\n{"env_steps": 2')
    assert plots.read_records(tmp_path) == [{"env_steps": 100, "return": [1.0]}]
    assert plots.read_records(tmp_path, "eval") == []
    with pytest.raises(json.JSONDecodeError):  # a finished run's file is read strictly
        read_jsonl(tmp_path / "metrics.jsonl")
    (tmp_path / "metrics.jsonl").write_text('{"env_steps": 1\n{"env_steps": 100}\n')
    with pytest.raises(json.JSONDecodeError):  # only the LAST line may be torn, even in a live run
        plots.read_records(tmp_path)


def test_write_json_replaces_the_file_whole_or_not_at_all(tmp_path):
    """metrics.write_json: the new JSON replaces the old in one rename; a write that fails (here the
    encoder, on a value JSON cannot hold) leaves the old file as it was and no half-written file."""
    from skill_mjx.metrics import write_json

    path = tmp_path / "results.json"
    write_json(path, {"a": 1})
    write_json(path, {"a": 2, "b": [1.5]})
    assert json.loads(path.read_text()) == {"a": 2, "b": [1.5]} and sorted(tmp_path.iterdir()) == [path]
    with pytest.raises(TypeError):
        write_json(path, {"a": object()})
    assert json.loads(path.read_text()) == {"a": 2, "b": [1.5]}
    assert [f.name for f in tmp_path.iterdir()] == ["results.json"]


def test_block_goal_summary_by_hand():
    """Two tasks × two rollouts of 3 steps; distances and lifts set by hand (block 21:24, goal 31:34)."""
    obs = np.zeros((4, 3, 34))
    obs[:, :, 31:34] = [0.5, 0.0, 0.025]  # goal on the floor
    obs[:, :, 21:24] = [0.5, 0.0, 0.025]
    # task 0: distances 0.3 → 0.1 → 0.2 and 0.4 → 0.3 → 0.25; the second lifts 3 cm at step 1
    obs[0, :, 21] += [0.3, 0.1, 0.2]
    obs[1, :, 21] += [0.4, 0.3, 0.25]
    obs[1, 1, 23] += 0.03
    # task 1: distances along y 0.2 → 0.2 → 0.2 and 0.1 → 0.04 → 0.06 (a 1 cm rise is not a lift)
    obs[2, :, 22] += [0.2, 0.2, 0.2]
    obs[3, :, 22] += [0.1, 0.04, 0.06]
    obs[3, 2, 23] += 0.01
    obs[3, 2, 33] += 0.01  # goal rises with it: the distance stays 0.06
    rows = plots.block_goal_summary(obs, np.array([0, 0, 1, 1]), ("push", "lift"))
    assert [r["task"] for r in rows] == ["push", "lift"] and [r["rollouts"] for r in rows] == [2, 2]
    np.testing.assert_allclose([rows[0][k] for k in ("start", "closest", "end")], [0.35, 0.175, 0.225])
    np.testing.assert_allclose([rows[1][k] for k in ("start", "closest", "end")], [0.15, 0.12, 0.13])
    # moved (largest distance from the start): task 0 by 0.2 and 0.15 (x; the lift's step is √(0.1² + 0.03²)),
    # task 1 by 0 and 0.06 (y at step 1; step 2 is √(0.04² + 0.01²))
    np.testing.assert_allclose([r["moved"] for r in rows], [0.175, 0.03])
    assert [r["lifted"] for r in rows] == [1, 0]

"""The Python API on one tiny point-mass run (the controller of a transfer run: tests/test_pipeline.py),
the eval report's statistics against hand counts, a task of one's own (docs/adding-a-task.md),
TensorBoard files."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import ROOT, in_process_cli, tiny_config
import skill_mjx
from skill_mjx import api, envs, evaluate_cli, tblog
from skill_mjx.train import train, write_run_config

_RUNS: dict = {}


def tiny_pretrain(tmp_path_factory) -> Path:
    """One tiny pretraining run (2 chunks) per test session, shared with test_explore.py."""
    if "pre" not in _RUNS:
        root = tmp_path_factory.mktemp("api-runs")
        train(tiny_config(total_env_steps=200, run_dir=str(root), run_name="pre"), verbose=False)
        _RUNS["pre"] = root / "pre"
    return _RUNS["pre"]


@pytest.fixture(scope="module")
def pre(tmp_path_factory):
    return tiny_pretrain(tmp_path_factory)


def tiny_model(tmp_path_factory) -> api.SkillModel:
    """`skill_mjx.load` of `tiny_pretrain`, once per session."""
    if "model" not in _RUNS:
        _RUNS["model"] = skill_mjx.load(tiny_pretrain(tmp_path_factory))
    return _RUNS["model"]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return tiny_model(tmp_path_factory)


# ------------------------------------------------------------------ the API


def readme_lines() -> list[str]:
    text = (ROOT / "docs" / "api.md").read_text()
    return re.search(r"```python\n(.*?)```", text, re.S).group(1).rstrip("\n").splitlines()


def test_readme_example_runs_as_written(pre):
    lines = readme_lines()
    assert len(lines) == 10
    code = "\n".join(lines).replace('"runs/my-run"', repr(str(pre)))
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "docs/api.md", "exec"), {})
    assert "success:" in out.getvalue() and "inferred z:" in out.getvalue()


def test_load_gives_the_trained_pieces(model, pre):
    assert isinstance(model, api.SkillModel) and model.kind == "pretrain"
    assert model.config.task == "pointmass-leftright" and model.env.num_tasks == 2
    assert (model.z_dim, model.history, model.episode_length) == (3, 2, 50)
    assert skill_mjx.load is api.load


def test_shapes_batching_and_jit(model):
    d, A = model.z_dim, model.env.action_size
    dist = model.embed(jnp.arange(2))
    assert dist.mean.shape == (2, d)
    assert model.embed(jnp.zeros((3, 2), jnp.int32)).sample(jax.random.PRNGKey(0)).shape == (3, 2, d)
    obs = jax.random.normal(jax.random.PRNGKey(1), (5, 4)) * 0.1
    z = dist.sample(jax.random.PRNGKey(2))
    a = model.act(obs[:, None], z[None])  # [5, 1, obs] x [1, 2, d] broadcast to [5, 2]
    assert a.shape == (5, 2, A) and bool(jnp.all(jnp.abs(a) <= 1))
    np.testing.assert_allclose(model.act(obs[0], z[1]), a[0, 1], atol=1e-6)  # unbatched = batched entry
    np.testing.assert_allclose(jax.jit(model.act)(obs[:, None], z[None]), a, atol=1e-6)
    as_arg = jax.jit(lambda m, o, zz: m.act(o, zz))(model, obs[:, None], z[None])
    np.testing.assert_allclose(as_arg, a, atol=1e-6)
    np.testing.assert_allclose(jax.vmap(model.act)(obs[:2], z), model.act(obs[:2], z), atol=1e-6)
    seg = jnp.broadcast_to(obs[:, None], (5, model.history + 1, 4))
    q = model.infer(seg, a[:, 0])
    assert q.mean.shape == (5, d)
    np.testing.assert_allclose(jax.jit(model.infer)(seg, a[:, 0]).mean, q.mean, atol=1e-6)
    assert model.q(obs, a[:, 0], z[0], 1).shape == (5,)
    assert jax.jit(lambda t: model.embed(t).mean)(jnp.arange(2)).shape == (2, d)
    with pytest.raises(ValueError, match="task ids"):
        model.embed(2)
    with pytest.raises(ValueError, match="H\\+1=3"):
        model.infer(obs[:, None], a[:, 0])


def test_act_is_the_policy_mean_and_deterministic(model):
    obs = jnp.full((3, 4), 0.05)
    z = model.embed(jnp.array([0, 1, 0])).mode()
    mean, _ = model.nets.policy.apply(model.params.policy, model.norm.normalize(obs), z)
    det = model.act(obs, z)
    np.testing.assert_array_equal(det, model.act(obs, z, deterministic=True, key=jax.random.PRNGKey(7)))
    np.testing.assert_allclose(det, jnp.tanh(mean), atol=1e-6)
    k1, k2 = jax.random.PRNGKey(1), jax.random.PRNGKey(2)
    s1 = model.act(obs, z, deterministic=False, key=k1)
    np.testing.assert_array_equal(s1, model.act(obs, z, deterministic=False, key=k1))
    assert not np.allclose(s1, model.act(obs, z, deterministic=False, key=k2))
    traced = jax.jit(lambda flag, k: model.act(obs, z, deterministic=flag, key=k))
    np.testing.assert_allclose(traced(True, k1), det, atol=1e-6)
    np.testing.assert_allclose(traced(False, k1), s1, atol=1e-6)
    with pytest.raises(ValueError, match="needs key"):
        model.act(obs, z, deterministic=False)


def test_rollout_and_evaluate_follow_the_protocol(model, pre):
    z = model.embed(jnp.arange(2)).mode()
    r = model.rollout(z, jax.random.PRNGKey(0), task=jnp.arange(2))
    assert r.obs.shape == (2, 51, 4) and r.action.shape == (2, 50, 2) and r.z.shape == (2, 50, 3)
    np.testing.assert_array_equal(r.z, jnp.broadcast_to(z[:, None], r.z.shape))  # z held
    np.testing.assert_allclose(r.action[:, 7], model.act(r.obs[:, 7], z), atol=1e-5)  # mean actions
    np.testing.assert_array_equal(r.ret, r.reward.sum(-1))
    # make eval and training-time evaluation: the same evaluator, the same key, the same numbers
    ev = model.evaluate()
    last = json.loads((pre / "eval.jsonl").read_text().splitlines()[-1])
    np.testing.assert_allclose(ev["success"], last["success"])
    np.testing.assert_allclose(ev["return"], last["return"], rtol=1e-6)
    assert ev["episode_success"].shape == (2, 2)


# ------------------------------------------------------------------ make eval: statistics


def test_t_quantiles_match_scipy():
    stats = pytest.importorskip("scipy.stats")
    for df in list(range(1, 41)) + [60, 100, 1000]:
        assert abs(evaluate_cli.t975(df) - stats.t.ppf(0.975, df)) < 2e-4, df


def test_eval_table_against_hand_counts():
    # one seed, two tasks, 10 episodes each: 7/10 and 0/10 successes
    succ = np.array([[1, 1, 1, 0, 1, 1, 0, 1, 0, 1], [0] * 10], float)
    ret = np.array([[3.0, 5.0] * 5, [0.0] * 10])
    rows = evaluate_cli.summarise([succ], [ret], ("a", "b"))
    a, b = rows
    assert (a["seeds"], a["episodes"], a["success"]["mean"]) == (1, 10, 0.7)
    # Wilson, z = 1.96: (p + z²/2n ± z·sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n)
    z2 = 1.959963984540054 ** 2
    centre, half = (0.7 + z2 / 20) / (1 + z2 / 10), 1.959963984540054 * math.sqrt(0.021 + z2 / 400) / (1 + z2 / 10)
    assert a["success"]["lo"] == pytest.approx(centre - half) and a["success"]["hi"] == pytest.approx(centre + half)
    assert (a["success"]["lo"], a["success"]["hi"]) == pytest.approx((0.3968, 0.8922), abs=1e-4)
    assert (b["success"]["lo"], b["success"]["hi"]) == pytest.approx((0.0, 0.2775), abs=1e-4)  # 0/10
    # return: mean 4, sd = sqrt(10/9), t_{0.975,9} = 2.262157
    half_r = 2.262157163 * math.sqrt(10 / 9) / math.sqrt(10)
    assert (a["return"]["mean"], a["return"]["lo"], a["return"]["hi"]) == pytest.approx((4.0, 4 - half_r, 4 + half_r))
    # three seeds with rates 0.5, 0.7, 0.9 on task a: mean 0.7, sd 0.2, t_{0.975,2} = 4.302653
    seeds = [np.array([[1] * k + [0] * (10 - k), [0] * 10], float) for k in (5, 7, 9)]
    rets = [np.array([[r] * 10, [1.0] * 10]) for r in (1.0, 2.0, 6.0)]
    a, b = evaluate_cli.summarise(seeds, rets, ("a", "b"))
    half = 4.302652730 * 0.2 / math.sqrt(3)
    assert a["seeds"] == 3 and a["episodes"] == 30 and a["success"]["per_seed"] == pytest.approx([0.5, 0.7, 0.9])
    assert (a["success"]["mean"], a["success"]["lo"], a["success"]["hi"]) == pytest.approx((0.7, 0.7 - half, 1.0))  # clipped
    sd = math.sqrt(((1 - 3) ** 2 + (2 - 3) ** 2 + (6 - 3) ** 2) / 2)
    assert (a["return"]["lo"], a["return"]["hi"]) == pytest.approx((3 - 4.302652730 * sd / math.sqrt(3), 3 + 4.302652730 * sd / math.sqrt(3)))
    assert (b["success"]["mean"], b["success"]["lo"], b["success"]["hi"]) == (0.0, 0.0, 0.0)
    table = evaluate_cli.format_table({"groups": [{"label": "x", "tasks": [a, b]}]})
    assert "0.70 [0.20, 1.00]" in table and "3.00 [-3.57, 9.57]" in table and "t, seeds" in table


def test_runs_of_one_setting_are_its_seeds(tmp_path):
    for name, seed, alpha2 in (("a0", 0, 0.0), ("a1", 1, 0.0), ("b0", 0, 0.01), ("b1", 1, 0.01)):
        d = tmp_path / "sweep" / "points" / name
        (d / "checkpoints").mkdir(parents=True)
        write_run_config(d, tiny_config(seed=seed, alpha2=alpha2, run_name=name))
    (tmp_path / "sweep" / "config.yaml").write_text("task: pointmass-leftright\n")  # a sweep root: no checkpoints
    runs = evaluate_cli.find_runs(tmp_path / "sweep")
    assert [r.name for r in runs] == ["a0", "a1", "b0", "b1"]
    groups = evaluate_cli.group_runs(runs)
    assert [[r.name for r in g["runs"]] for g in groups] == [["a0", "a1"], ["b0", "b1"]]
    assert [g["label"] for g in groups] == ["pointmass-leftright (alpha2=0.0)", "pointmass-leftright (alpha2=0.01)"]


def test_eval_cli_prints_the_table_last_and_writes_json(pre, capsys):
    assert evaluate_cli.main(["--run", str(pre), "--task", "right"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1].startswith("CI: ") and lines[-2].split()[:4] == ["pointmass-leftright", "right", "1", "2"]
    assert lines[-2].endswith("Wilson/t, episodes")
    report = json.loads((pre / "eval-report.json").read_text())
    (row,) = report["groups"][0]["tasks"]
    assert row["task"] == "right" and row["episodes"] == 2 and 0.0 <= row["success"]["lo"] <= row["success"]["hi"] <= 1.0
    with pytest.raises(SystemExit, match="neither the task"):
        evaluate_cli.main(["--run", str(pre), "--task", "nope"])


# ------------------------------------------------------------------ a task of one's own


def _doc_block(lang: str) -> str:
    text = (ROOT / "docs" / "adding-a-task.md").read_text()
    return re.search(rf"```{lang}\n(.*?)```", text, re.S).group(1)


def test_a_task_lookup_imports_the_task_modules_variable(tmp_path, monkeypatch):
    """envs.resolve (under make, train(Config(task=...)), skill_mjx.load) imports SKILL_MJX_TASK_MODULES
    when it meets a name not registered: a family of one's own resolves, its module imported then and
    only then; a broken entry is named; a name still unknown after the import says so."""
    mod = tmp_path / "own_family_mod.py"
    mod.write_text("from skill_mjx import envs\n"
                   "envs.register('own-fam-pre', lambda: None)\nenvs.register('own-fam-tr', lambda: None)\n"
                   "envs.register_family('own-fam', 'own-fam-pre', 'own-fam-tr')\n")
    monkeypatch.setenv(envs.TASK_MODULES_VAR, str(mod))
    assert envs.resolve("pointmass-4goal") == "pointmass-4goal" and "own_family_mod" not in sys.modules
    assert envs.resolve("own-fam", stage="transfer") == "own-fam-tr" and "own_family_mod" in sys.modules
    assert envs.resolve("own-fam") == "own-fam-pre"
    with pytest.raises(envs.UnknownTaskError, match="unknown task 'own-fam-typo'.*did you mean 'own-fam"):
        envs.resolve("own-fam-typo")
    monkeypatch.setenv(envs.TASK_MODULES_VAR, str(tmp_path / "missing.py"))
    with pytest.raises(envs.TaskModuleError, match="no such file: .*missing.py"):
        envs.resolve("not-a-task")


def test_own_task_from_the_users_folder_runs_and_fits_the_learner(tmp_path):
    folder = tmp_path / "my_tasks"
    folder.mkdir()
    (folder / "reach.xml").write_text(_doc_block("xml"))
    (folder / "reach.py").write_text(_doc_block("python"))
    # what every command line does with SKILL_MJX_TASK_MODULES (make ... TASK_MODULES=my_tasks/reach.py)
    assert envs.import_task_modules(str(folder / "reach.py")) == [str(folder / "reach.py")]
    module = sys.modules["reach"]  # imported under its file name: a later `import reach` is this module
    env = envs.make("reach-updown")  # registered "reach-updown" (once per process)
    assert isinstance(env, module.Reach) and "reach-updown" in envs.names()
    assert envs.import_task_modules(str(folder / "reach.py")) and sys.modules["reach"] is module  # imported once
    s = jax.jit(env.reset)(jax.random.PRNGKey(0), 1)
    s = jax.jit(env.step)(s, jnp.array([0.0, -1.0]))
    assert s.obs.shape == (4,) and s.info["extras"].shape == (1,) and bool(jnp.isfinite(s.reward))
    # the scene may not reach outside its folder
    from skill_mjx.envs.scene import UnsafeSceneError, load_model

    (tmp_path / "outside.xml").write_text("<mujoco/>")
    (folder / "escape.xml").write_text('<mujoco><include file="../outside.xml"/></mujoco>')
    with pytest.raises(UnsafeSceneError, match="points outside"):
        load_model("escape.xml", root=str(folder))
    # the learner's chunk on it, traced (every attribute, shape and dtype of the env it reads; `train(cfg,
    # env=env)` and `make pretrain TASK=reach-updown TASK_MODULES=my_tasks/reach.py` run this chunk). Its
    # physics ran above; the chunk is not compiled here (this scene's would be the suite's costliest, ~40
    # CPU-s): the fault suite's runs train a task module of the tests' own through SKILL_MJX_TASK_MODULES
    # for real (tests/fast_pointmass.py, tests/soak.py)
    from skill_mjx.learner import hparams_from, make_train_step

    cfg = tiny_config(task="reach-updown")
    learner = make_train_step(cfg, env)
    state = jax.eval_shape(learner.init, jax.random.PRNGKey(0), hparams_from(cfg))
    after, m = jax.eval_shape(learner.step, state)  # the check: tracing fails on what does not fit
    assert after.env_state.obs.shape == (cfg.num_envs, 4) and state.env_state.info["extras"].shape == (cfg.num_envs, 1)
    assert all(m[k].shape == () for k in ("loss/critic", "loss/actor", "loss/inference"))
    assert m["embedding/kl"].shape == (2, 2) and m["episodes"].shape == (2,)


def test_task_modules_missing_or_failing_are_one_line(tmp_path, monkeypatch):
    (tmp_path / "broken.py").write_text("raise RuntimeError('no scene here')\n")
    (tmp_path / "json.py").write_text("")  # a file named like a module already imported
    cases = [(str(tmp_path / "json.py"), f"error: SKILL_MJX_TASK_MODULES: {tmp_path / 'json.py'} would replace the "
                                         f"module 'json' already imported from {json.__file__}; rename the file"),
             (str(tmp_path / "nope.py"), f"error: SKILL_MJX_TASK_MODULES: no such file: {tmp_path / 'nope.py'}"),
             (str(tmp_path / "broken.py"), f"error: SKILL_MJX_TASK_MODULES: importing {tmp_path / 'broken.py'} failed: "
                                           "RuntimeError: no scene here"),
             ("no_such_tasks_module", "error: SKILL_MJX_TASK_MODULES: importing no_such_tasks_module failed: "
                                      "ModuleNotFoundError: No module named 'no_such_tasks_module'")]
    for spec, line in cases:
        monkeypatch.setenv("SKILL_MJX_TASK_MODULES", spec)
        rc, out, err = in_process_cli("pretrain", "--task", "pointmass", f"run_dir={tmp_path / 'runs'}")
        assert (rc, out, err.strip().splitlines()) == (2, "", [line])
    assert "broken" not in sys.modules and sys.modules["json"] is json and not (tmp_path / "runs").exists()
    monkeypatch.delenv("SKILL_MJX_TASK_MODULES")
    rc, _, err = in_process_cli("pretrain", "--task", "reach-downup", f"run_dir={tmp_path / 'runs'}")
    assert rc == 2 and err.strip().endswith("(a task of your own: SKILL_MJX_TASK_MODULES=path/to/module.py)"), err


# ------------------------------------------------------------------ TensorBoard


def test_event_files_beside_the_jsonl_parse(pre):
    files = tblog.event_files(pre)
    assert files and all(f.parent == pre for f in files) and (pre / "metrics.jsonl").is_file()
    scalars = tblog.read_scalars(pre)
    for tag in ("loss/critic", "loss/actor", "loss/inference", "entropy/policy", "embedding/entropy/left",
                "embedding/kl/left/right", "embedding/kl/right/left", "success/left", "env_steps_per_s",
                "eval/success/left", "eval/return/right"):
        assert tag in scalars, (tag, sorted(scalars))
    assert "embedding/kl/left/left" not in scalars
    assert [s for s, _ in scalars["loss/critic"]] == [100, 200]
    records = [json.loads(line) for line in (pre / "metrics.jsonl").read_text().splitlines()]
    assert [v for _, v in scalars["loss/critic"]] == pytest.approx([r["loss/critic"] for r in records], rel=1e-6)
    assert scalars["eval/success/left"] == [(200, pytest.approx(json.loads((pre / "eval.jsonl").read_text())["success"][0]))]


def test_event_reader_checks_crc_and_applies_purge(tmp_path):
    w = tblog.TensorBoardWriter(tmp_path, ("a", "b"))
    for step in (100, 200, 300):
        w.write({"env_steps": step, "loss/critic": step / 100, "success": [None, 0.5]})
    assert tblog.read_scalars(tmp_path)["loss/critic"][-1] == (300, 3.0)  # on disk when write returns
    w = tblog.TensorBoardWriter(tmp_path, ("a", "b"))  # a resume from step 200: re-writes 200 and on
    w.write({"env_steps": 200, "loss/critic": 9.0})
    got = tblog.read_scalars(tmp_path)
    assert got["loss/critic"] == [(100, 1.0), (200, 9.0)] and got["success/b"] == [(100, 0.5)]
    assert "success/a" not in got  # None (no finished episode) is skipped
    f = tblog.event_files(tmp_path)[0]
    data = bytearray(f.read_bytes())
    data[-3] ^= 0xFF
    bad = tmp_path / "bad" / f.name
    bad.parent.mkdir()
    bad.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum"):
        tblog.read_scalars(bad)
    assert tblog.masked_crc32c(b"") == 0xA282EAD8  # crc32c("") = 0
    assert tblog.crc32c(b"123456789") == 0xE3069283  # the CRC-32C check value

"""Pretrain -> checkpoint -> resume / transfer, sweeps and the CLI's bad-input path."""

import json
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import fast_pointmass
from helpers import CHUNK, ROOT, TINY, cli_here, run_module, subprocess_env, tiny_config
from skill_mjx import checkpoint
from skill_mjx.config import Config
from skill_mjx.learner import hparams_from
from skill_mjx.train import train
from skill_mjx.transfer import load_skills, run_transfer

# The pipeline's runs train the point mass's pure-JAX twin family (tests/fast_pointmass.py: pretraining on
# the left-right twin, transfer to the sequence twin) with the point mass's experiment files; the
# processes started here import it through SKILL_MJX_TASK_MODULES. The MJX point mass's pretraining and
# load run in tests/test_api.py; the CLI over processes trains the twin too (tests/test_parallel.py).
FAMILY, TASK = fast_pointmass.FAMILY, fast_pointmass.NAME
PRETRAIN = ["--task", FAMILY, "--config", "experiments/pointmass.yaml"]


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _strip(records):
    return [{k: v for k, v in r.items() if k not in ("chunk_seconds", "env_steps_per_s")} for r in records]


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    """A tiny pretraining run of the twin family, 4 chunks, through the CLI."""
    root = tmp_path_factory.mktemp("runs")
    res = run_module("pretrain", *PRETRAIN, *TINY, "total_env_steps=400", f"run_dir={root}", "run_name=pre", env=fast_pointmass.ENV)
    assert res.returncode == 0, res.stderr
    return root / "pre"


def test_resume_in_new_process_is_bit_identical(tmp_path, pretrained):
    straight = yaml.safe_load((pretrained / "config.yaml").read_text())
    assert straight["total_env_steps"] == 400
    # half the run, then a new process resumes it to the full length
    res = run_module("pretrain", *PRETRAIN, *TINY, "total_env_steps=200", f"run_dir={tmp_path}", "run_name=half", env=fast_pointmass.ENV)
    assert res.returncode == 0, res.stderr
    assert checkpoint.list_checkpoints(tmp_path / "half") == [200]
    res = run_module("pretrain", "--resume", "--run", str(tmp_path / "half"), "total_env_steps=400", env=fast_pointmass.ENV)
    assert res.returncode == 0, res.stderr
    assert "resuming" in res.stdout
    cfg = Config(**{**straight, "policy_hidden": tuple(straight["policy_hidden"]), "q_hidden": tuple(straight["q_hidden"]),
                    "inference_hidden": tuple(straight["inference_hidden"])})
    from skill_mjx import envs
    from skill_mjx.learner import make_train_step

    learner = make_train_step(cfg, envs.make(cfg.task))
    target = jax.eval_shape(lambda: learner.init(jax.random.PRNGKey(0), hparams_from(cfg)))
    a, _ = checkpoint.restore(pretrained, target, cfg)
    b, meta = checkpoint.restore(tmp_path / "half", target, cfg.replace(run_name="half", run_dir=str(tmp_path)))
    assert meta["step"] == 400
    for x, y in zip(_leaves(a), _leaves(b)):
        np.testing.assert_array_equal(x, y)
    from skill_mjx.metrics import read_jsonl

    assert _strip(read_jsonl(pretrained / "metrics.jsonl")) == _strip(read_jsonl(tmp_path / "half" / "metrics.jsonl"))
    assert read_jsonl(pretrained / "eval.jsonl") == read_jsonl(tmp_path / "half" / "eval.jsonl")


def test_resume_refuses_to_change_the_architecture(pretrained):
    res = cli_here("pretrain", "--resume", "--run", str(pretrained), "embedding=bernoulli")
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == ["error: cannot change embedding when resuming; only checkpoint_every, checkpoint_keep, time_limit_s, total_env_steps"]


@pytest.fixture(scope="module")
def transferred(tmp_path_factory, pretrained):
    """A tiny transfer (method ours, z_period 10) of the fixture's skills to the sequence twin: its
    result, the skills it trained with, and the checkpoint's policy read before it ran."""
    before = _leaves(load_skills(pretrained)[0].policy)
    cfg = tiny_config(total_env_steps=1000, z_period=10, history=0, run_dir=str(tmp_path_factory.mktemp("transfer")),
                      run_name="transfer")
    result, skills = run_transfer(cfg, FAMILY, "ours", str(pretrained), verbose=False)
    return result, skills, before


def test_transfer_keeps_frozen_policy_bit_identical(pretrained, transferred):
    result, skills, before = transferred
    assert result.history[-1]["updates"] > 0
    info = json.loads((result.run_dir / "transfer.json").read_text())  # what load/plot/eval read back
    assert info == {"family": FAMILY, "method": "ours", "ckpt": str(pretrained), "z_period": 10}
    for x, y in zip(before, _leaves(skills.policy)):
        np.testing.assert_array_equal(x, y)
    # the transfer state holds only the controller: no tensor of the frozen skills is trained
    assert result.state.params.policy["params"]["MLP_0"]["Dense_0"]["kernel"].shape[0] == 5  # x = obs (4) + phase flag (1)
    skills_after, _ = load_skills(pretrained)  # nor written back
    for x, y in zip(before, _leaves(skills_after.policy)):
        np.testing.assert_array_equal(x, y)


class _MeteredTask:
    """The transfer task with one more per-step metric, the observation's first coordinate."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        return getattr(self._env, name)

    def _meter(self, state):
        return state.replace(metrics={**state.metrics, "x0": state.obs[0]})

    def reset(self, key, task=None):
        return self._meter(self._env.reset(key, task))

    def step(self, state, action):
        return self._meter(self._env.step(state, action))


def test_skill_env_reports_the_tasks_metrics_per_task_step(pretrained):
    """A transfer's macro step (z held for z_period task steps) reports the task's metrics beyond
    success as their mean over its task steps, and success as the last step's, so its env/<name> reads
    as a scratch run's: against the same task steps taken one by one."""
    from skill_mjx import envs
    from skill_mjx.transfer import SkillEnv

    task_env = _MeteredTask(envs.make(FAMILY, stage="transfer"))
    env = SkillEnv(task_env, load_skills(pretrained)[0], 3)
    s = env.reset(jax.random.PRNGKey(0))
    assert set(s.metrics) == {"success", "x0"} and float(s.metrics["x0"]) == 0.0
    u = jnp.full((env.action_size,), 0.7)
    nxt = env.step(s, u)
    inner, x0 = s.info["inner"], []
    for _ in range(3):
        inner = task_env.step(inner, env.skill_action(inner.obs, env._to_z(u)))
        x0.append(float(inner.metrics["x0"]))
    assert max(x0) - min(x0) > 1e-4  # the point moved: a mean and the last step's value differ
    assert float(nxt.metrics["x0"]) == pytest.approx(np.mean(x0), rel=1e-5, abs=1e-7)
    assert float(nxt.metrics["success"]) == float(inner.metrics["success"])
    np.testing.assert_allclose(nxt.obs[:4], inner.obs, rtol=1e-6, atol=1e-7)


def test_transfer_controller_choose_z(transferred):
    """skill_mjx.load of a transfer run: the controller's choice of z, batched and jitted, in the box
    of the skills' embeddings, and its rollouts redraw z every z_period steps."""
    import skill_mjx
    from skill_mjx import api

    controller = skill_mjx.load(transferred[0].run_dir)
    assert isinstance(controller, api.TransferModel) and controller.method == "ours"
    assert controller.z_period == 10  # read off the logged env steps (config.yaml stores z_period=0)
    assert isinstance(controller.skills, api.SkillModel)
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 3, 5)) * 0.1  # x = obs (4) + phase flag (1)
    z = controller.choose_z(x)
    assert z.shape == (2, 3, controller.z_dim)
    np.testing.assert_allclose(jax.jit(controller.choose_z)(x), z, atol=1e-6)
    np.testing.assert_array_equal(controller.choose_z(x), z)
    np.testing.assert_allclose(controller.choose_z(x[1, 2]), z[1, 2], atol=1e-6)
    zs = controller.choose_z(x, deterministic=False, key=jax.random.PRNGKey(3))
    assert zs.shape == z.shape and not np.allclose(zs, z)
    # z lies in the box the controller's action [-1, 1] is mapped onto (every task's mean ± 3 std)
    d = controller.skills.embed(jnp.arange(2))
    lo = jnp.min(d.mean - 3 * jnp.exp(d.log_std), 0) - 1e-5
    hi = jnp.max(d.mean + 3 * jnp.exp(d.log_std), 0) + 1e-5
    assert bool(jnp.all((z >= lo) & (z <= hi)))
    r = controller.rollout(key=jax.random.PRNGKey(0), batch=2)
    assert r.obs.shape == (2, 101, 4) and r.z.shape == (2, 100, controller.z_dim)
    blocks = np.asarray(r.z).reshape(2, 10, 10, -1)  # z redrawn every z_period = 10 steps
    np.testing.assert_array_equal(blocks, np.broadcast_to(blocks[:, :, :1], blocks.shape))


def test_transfer_tunes_the_controllers_alpha3(tmp_path, pretrained):
    """lr_alpha3 > 0 reaches the transfer's learner: the controller's α3 is moved by SAC's rule
    (learner.alpha_step, checked by hand in test_learner; its target is target_entropy times the
    action's size, here z's), so a target far above the controller's entropy raises α3 chunk after
    chunk. (docs/results.md §4y: at the transfer files' fixed α3 the controllers' entropy collapses.)"""
    from skill_mjx.metrics import read_jsonl

    cfg = tiny_config(total_env_steps=3000, z_period=10, history=0, alpha3=0.01, lr_alpha3=0.001, target_entropy=10.0,
                      run_dir=str(tmp_path), run_name="tuned")
    run_transfer(cfg, FAMILY, "ours", str(pretrained), verbose=False)
    rows = read_jsonl(tmp_path / "tuned" / "metrics.jsonl")
    used = [r["learner/alpha3"] for r in rows]  # the α3 the chunk's last update used
    # H̄ = 10 nats a dimension of z lies above any squashed Gaussian's entropy on [-1, 1] (log 2 a dimension), so
    # every update raises α3; a transfer that dropped lr_alpha3 would log no learner/alpha3 at all
    assert len(used) == 3 and 0.01 < used[0] < used[1] < used[2], used


def test_transfer_cli_scratch_and_method_checks(tmp_path, pretrained):
    """The CLI's transfer path (scratch: no checkpoint) and its method checks; `ours` through
    run_transfer is test_transfer_keeps_frozen_policy_bit_identical, the same code below the CLI."""
    res = cli_here("transfer", "--task", FAMILY, "--method", "taskid", "--ckpt", str(pretrained))
    assert res.returncode == 2 and "needs skills pretrained with embedding=taskid" in res.stderr
    res = run_module("transfer", "--task", FAMILY, "--config", "experiments/transfer-pointmass.yaml", "--method",
                     "scratch", *TINY, "total_env_steps=500", f"run_dir={tmp_path}", "run_name=s", env=fast_pointmass.ENV)
    assert res.returncode == 0, res.stderr
    info = json.loads((tmp_path / "s" / "transfer.json").read_text())
    assert info == {"family": FAMILY, "method": "scratch", "ckpt": None, "z_period": 1}


def test_sweep_one_point_per_axis(tmp_path):
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({
        "task": TASK, **{k: yaml.safe_load(v) for k, v in (o.split("=") for o in TINY)},
        "total_env_steps": 200, "run_dir": str(tmp_path), "run_name": "sw",
        "grid": {"alpha1": ["1e-2"], "alpha2": [0.0, 0.01], "alpha3": [0.05], "seed": [0]},  # "1e-2": YAML's string
    }))
    res = run_module("sweep", "--exp", str(sweep), env=fast_pointmass.ENV)
    assert res.returncode == 0, res.stderr
    points = json.loads((tmp_path / "sw" / "points.json").read_text())
    assert [p["point"]["alpha2"] for p in points] == [0.0, 0.01]
    assert [p["point"]["alpha1"] for p in points] == [0.01, 0.01]  # recorded as the typed value used
    assert all(len(p["success"]) == 2 for p in points)
    assert (tmp_path / "sw" / "points" / "1" / "metrics.jsonl").read_text().count("\n") == 2


UNKNOWN_TASK = ["pretrain", "--task", "pointmas"]  # the bad-input case run as a process


@pytest.mark.parametrize("args,message", [
    (["pretrain", "--task", "pointmass", "alpah2=0.1"], "unknown config key 'alpah2'; did you mean 'alpha2'?"),
    (["pretrain", "--task", "pointmass", "alpha2=-1"], "alpha2 must be >= 0, got -1.0"),
    (["pretrain", "--task", "pointmass", "batch_size=0"], "batch_size must be > 0, got 0"),
    (["pretrain", "--task", "pointmass", "num_envs=many"], "num_envs must be an integer, got 'many'"),
    (UNKNOWN_TASK, "unknown task 'pointmas' (did you mean 'pointmass'?)"),
    (["pretrain", "--task", "pointmass", "place_scale=0.3"], "task 'pointmass-leftright' takes no place_scale"),
    (["pretrain", "--config", "experiments/nope.yaml"], "experiment file not found: experiments/nope.yaml"),
    (["sweep", "--exp", "experiments/nope.yaml"], "experiment file not found"),
    (["pretrain", "--task", "pointmass", "-:"], "unrecognized arguments: -:"),  # argparse's errors: one line too
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, args, message):
    # the unknown task through `python -m skill_mjx`, the others through cli.main in this process
    run = run_module if args == UNKNOWN_TASK else cli_here
    res = run(*args, *([f"run_dir={tmp_path}"] if args[0] == "pretrain" else []))
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("path", sorted((ROOT / "experiments").glob("*.yaml")), ids=lambda p: p.name)
def test_every_experiment_file_loads_and_validates(path):
    """Each committed experiment file is what its command would read: a sweep (a grid) through load_sweep,
    every point checked; a run's file through config.load (a Config validates itself as it is made); and
    its task (or family) resolves to a task the registry holds."""
    from skill_mjx import envs
    from skill_mjx.config import load, read_file
    from skill_mjx.sweep import load_sweep

    if "grid" in read_file(path):
        cfg, points = load_sweep(path)
        assert points
    else:
        cfg = load(path)
    assert envs.resolve(cfg.task, "transfer" if path.name.startswith("transfer-") else "pretrain") in envs.names()


def test_sweep_grid_override_replaces_and_adds_axes(tmp_path):
    from skill_mjx.config import ConfigError
    from skill_mjx.sweep import load_sweep

    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({"task": "pointmass-4goal", "grid": {"alpha2": [0.01, 0.1], "seed": [0, 1, 2]}}))
    _, points = load_sweep(sweep)
    assert len(points) == 6
    _, points = load_sweep(sweep, {"alpha2": [0.02], "alpha1": [0.1, 0.3]})
    assert points == [{"alpha2": 0.02, "seed": s, "alpha1": a} for s in (0, 1, 2) for a in (0.1, 0.3)]
    with pytest.raises(ConfigError, match="not a traced setting"):
        load_sweep(sweep, {"num_envs": [4]})
    with pytest.raises(ConfigError, match="alpha1 must be >= 0"):
        load_sweep(sweep, {"alpha1": [-1.0]})
    from skill_mjx.sweep import run_sweep  # a plain setting of a grid axis is refused, not silently overridden

    with pytest.raises(ConfigError, match="alpha2: an axis of this sweep's grid"):
        run_sweep(sweep, write=False, overrides={"alpha2": "0.5", "num_envs": "4"})


def test_ctrl_c_outside_the_training_loop_is_one_line(monkeypatch, capsys, tmp_path):
    """Ctrl-C while the run is being set up (before the loop's signal handler): exit 130, one line."""
    from skill_mjx import cli as cli_mod, envs

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(envs, "make", interrupted)
    rc = cli_mod.main(["pretrain", "--task", "pointmass", f"run_dir={tmp_path}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 130 and len(err) == 1 and err[0].startswith("interrupted: pretrain stopped"), err


def test_transfer_sweep_points_equal_single_transfers(tmp_path, pretrained):
    """A transfer sweep over two pretraining runs (different skills) is one vmapped program whose
    point i trains what a single transfer of run i with the same seed trains: each point's env runs
    its own frozen skills (point 1, whose skills are not point 0's, against its single run). A single
    transfer's chunk takes the skills as an argument: the program of another run's skills is the
    same program (one compile). Then the CLI's bad input for sweeps of transfers."""
    from skill_mjx.learner import make_train_step
    from skill_mjx.train import read_run_config
    from skill_mjx.transfer import run_transfer_sweep, transfer_env

    # the fixture's settings with another seed: its programs, already in the compile cache
    pre2 = train(read_run_config(pretrained).replace(seed=1, run_dir=str(tmp_path), run_name="pre2"), verbose=False).run_dir
    cfg = tiny_config(total_env_steps=400, z_period=10, history=0, run_dir=str(tmp_path))
    run_dir, summary, states = run_transfer_sweep(cfg.replace(run_name="tsw"), FAMILY, "ours",
                                                  [pretrained, pre2], seeds=[3, 4], verbose=False)
    assert [p["point"] for p in summary] == [{"seed": 3, "ckpt": str(pretrained)}, {"seed": 4, "ckpt": str(pre2)}]
    single, _ = run_transfer(cfg.replace(seed=4, run_name="one"), FAMILY, "ours", str(pre2), verbose=False)
    point = lambda i: _leaves(jax.tree.map(lambda a: a[i], states.params))  # noqa: E731
    for x, y in zip(point(1), _leaves(single.state.params)):
        np.testing.assert_allclose(x, y, rtol=2e-4, atol=2e-5)
    assert summary[1]["success"] == pytest.approx(single.evals[-1]["success"], abs=1e-6)
    other = make_train_step(single.learner.config, transfer_env(FAMILY, "ours", load_skills(pretrained)[0], 10))
    assert other.step.lower(single.state).as_text() == single.learner.step.lower(single.state).as_text()
    assert any(not np.allclose(x, y) for x, y in zip(point(0), point(1)))  # other skills, other seed
    for i, ckpt in enumerate([pretrained, pre2]):
        info = json.loads((run_dir / "points" / str(i) / "transfer.json").read_text())
        assert info == {"family": FAMILY, "method": "ours", "ckpt": str(ckpt), "z_period": 10}

    tiny = [*TINY, "total_env_steps=200", "z_period=10", "history=0", f"run_dir={tmp_path}"]
    res = cli_here("transfer", "--task", FAMILY, "--method", "ours", "--ckpt", str(tmp_path / "nope"), *tiny)
    assert res.returncode == 2 and "pretraining run folder not found" in res.stderr
    res = cli_here("transfer", "--task", FAMILY, "--method", "ours", "--ckpt", str(run_dir), "--points", "5", *tiny)
    assert res.returncode == 2 and "--points [5] not in sweep" in res.stderr
    res = cli_here("transfer", "--task", FAMILY, "--method", "scratch", "--ckpt", f"{pretrained},{pre2}", *tiny)
    assert res.returncode == 2 and "give seeds, not checkpoints" in res.stderr


def test_skills_export_stands_in_for_its_run(tmp_path, pretrained):
    """`skill_mjx export`: the networks and observation statistics without the replay or optimiser
    state. A transfer sweep over [the run, its export] with one seed is one program whose two
    points train the same controller; `skill_mjx.load` evaluates the export as the run."""
    import skill_mjx
    from skill_mjx import export
    from skill_mjx.transfer import run_transfer_sweep

    source = tmp_path / "source"  # a copy of the run, deleted once exported: the export stands alone
    shutil.copytree(pretrained, source)
    res = run_module("export", "--run", str(source), "--to", str(tmp_path / "skills"), env=fast_pointmass.ENV)
    assert res.returncode == 0, res.stderr
    shutil.rmtree(source)
    dest = tmp_path / "skills"
    info = json.loads((dest / export.SKILLS_FILE).read_text())
    assert info == {"format": 1, "source": str(source), "step": 400, "devices": 1}
    meta = checkpoint.read_meta(dest, 400)
    assert {leaf["path"].split("]")[0] + "]" for leaf in meta["leaves"]} == {"['params']", "['norm']"}
    # the replay and optimiser state stay behind: a third of the run's array bytes at most (by the
    # leaves' shapes, not the files, whose compression depends on tensorstore's version)
    nbytes = lambda m: sum(np.prod(x["shape"], dtype=int) * np.dtype(x["dtype"]).itemsize for x in m["leaves"])  # noqa: E731
    assert nbytes(meta) < nbytes(checkpoint.read_meta(pretrained, 400)) / 3
    a, _ = load_skills(pretrained)
    b, _ = load_skills(dest)
    assert a.nets == b.nets
    for x, y in zip(_leaves((a.policy, a.embedding, a.inference, a.norm)), _leaves((b.policy, b.embedding, b.inference, b.norm))):
        np.testing.assert_array_equal(x, y)
    cfg = tiny_config(total_env_steps=400, z_period=10, history=0, run_dir=str(tmp_path))
    _, summary, states = run_transfer_sweep(cfg.replace(run_name="tsw"), FAMILY, "ours", [pretrained, dest],
                                            seeds=[3, 3], verbose=False)
    for x in _leaves(states.params):
        np.testing.assert_array_equal(x[0], x[1])
    assert summary[0]["success"] == summary[1]["success"]
    ev_run, ev_export = skill_mjx.load(pretrained).evaluate(), skill_mjx.load(dest).evaluate()
    np.testing.assert_array_equal(ev_run["return"], ev_export["return"])


def test_load_in_a_new_process_imports_the_task_modules(pretrained):
    """skill_mjx.load reads SKILL_MJX_TASK_MODULES as the command lines do: a fresh Python process
    (the twin not imported) loads the twin's run with the variable set, and without it names the
    unknown task and the variable."""
    code = f"import skill_mjx; m = skill_mjx.load({str(pretrained)!r}); print(m.config.task, m.env.num_tasks)"
    base = {k: v for k, v in subprocess_env().items() if k != "SKILL_MJX_TASK_MODULES"}

    def run(extra):
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env={**base, **extra})

    res = run(fast_pointmass.ENV)
    assert res.returncode == 0 and res.stdout.split() == [TASK, "2"], res.stderr[-2000:]
    res = run({})
    hint = "(a task of your own: SKILL_MJX_TASK_MODULES=path/to/module.py)"
    assert res.returncode == 1 and f"unknown task '{TASK}'" in res.stderr and res.stderr.strip().endswith(hint), res.stderr


def test_skills_export_refuses_bad_input_and_leaves_nothing(tmp_path, pretrained):
    from skill_mjx import export
    from skill_mjx.config import ConfigError

    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "keep.txt").write_text("mine")
    with pytest.raises(ConfigError, match="exists; export to a new folder"):
        export.export_skills(pretrained, tmp_path / "taken")
    assert [f.name for f in (tmp_path / "taken").iterdir()] == ["keep.txt"]
    empty = tmp_path / "empty"  # a run folder whose checkpoints are gone
    empty.mkdir()
    (empty / "config.yaml").write_text((pretrained / "config.yaml").read_text())
    with pytest.raises(checkpoint.CheckpointError, match="no valid checkpoint to export"):
        export.export_skills(empty, tmp_path / "out")
    with pytest.raises(ConfigError, match="neither a run folder"):
        export.export_skills(tmp_path / "taken", tmp_path / "out")
    (empty / "transfer.json").write_text("{}")
    with pytest.raises(ConfigError, match="is a transfer run; export the pretraining run"):
        export.export_skills(empty, tmp_path / "out")
    with pytest.raises(checkpoint.CheckpointError, match="checkpoint 123 "):
        export.export_skills(pretrained, tmp_path / "out", step=123)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["empty", "taken"]  # no export, no hidden temp folder
    dest = export.export_skills(pretrained, tmp_path / "ok", step=400)  # a checkpoint named by its step
    assert json.loads((dest / export.SKILLS_FILE).read_text())["step"] == 400
    with pytest.raises(ConfigError, match="already a skills export"):
        export.export_skills(dest, tmp_path / "again")
    (dest / export.SKILLS_FILE).write_text("{not json")
    with pytest.raises(ConfigError, match="skills.json is unreadable"):
        load_skills(dest)
    res = cli_here("export", "--run", str(tmp_path / "nope"), "--to", str(tmp_path / "x"))
    assert res.returncode == 2 and res.stderr.strip().splitlines() == [f"error: run folder {tmp_path / 'nope'} does not exist"]


def test_time_limit_stops_after_a_chunk_and_the_run_resumes(tmp_path):
    """time_limit_s: the loop stops after the chunk that passes it, with a final evaluation and
    checkpoint there; resuming without the limit goes on to total_env_steps."""
    cfg = tiny_config(task=TASK, total_env_steps=3 * CHUNK, eval_every=0, time_limit_s=1e-6, run_dir=str(tmp_path),
                      run_name="capped")
    res = train(cfg, verbose=False)
    assert res.time_limited and not res.interrupted
    assert [r["env_steps"] for r in res.history] == [CHUNK]
    assert [e["env_steps"] for e in res.evals] == [CHUNK]  # eval_every=0 evaluates only at the end: here
    assert checkpoint.list_checkpoints(res.run_dir) == [CHUNK]
    lean = tmp_path / "lean"  # the same folder with its checkpoint as a lean copy (carry.py), resumed the same way
    shutil.copytree(res.run_dir, lean, ignore=shutil.ignore_patterns("checkpoints"))
    checkpoint.save_lean_copy(res.run_dir, lean)
    more = train(cfg.replace(time_limit_s=0.0), verbose=False, run_dir=res.run_dir, resume=True)
    assert not more.time_limited
    assert [r["env_steps"] for r in more.history] == [CHUNK, 2 * CHUNK, 3 * CHUNK]
    assert checkpoint.list_checkpoints(res.run_dir)[-1] == 3 * CHUNK
    carried = train(cfg.replace(time_limit_s=0.0), verbose=False, run_dir=lean, resume=True)
    assert [r["env_steps"] for r in carried.history] == [CHUNK, 2 * CHUNK, 3 * CHUNK]
    assert carried.history[1]["learner/ready_frac"] < more.history[1]["learner/ready_frac"]  # its replay refilled first
    assert int(carried.state.updates) < int(more.state.updates)


def test_sweep_time_limit_saves_every_point_where_it_stopped(tmp_path):
    from skill_mjx.sweep import run_sweep

    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({
        "task": TASK, **{k: yaml.safe_load(v) for k, v in (o.split("=") for o in TINY)},
        "total_env_steps": 5 * CHUNK, "time_limit_s": 1e-6, "grid": {"seed": [0, 1]}}))
    run_dir, summary, _ = run_sweep(sweep, verbose=False, run_dir=str(tmp_path), overrides={"run_name": "sw"})
    assert [(s["env_steps"], s["time_limited"]) for s in summary] == [(CHUNK, True)] * 2
    for i in (0, 1):
        assert checkpoint.list_checkpoints(run_dir / "points" / str(i)) == [CHUNK]
    # a sweep exports point by point, in the layout a transfer reads (CKPT=<sweep export>)
    from skill_mjx.export import export_skills
    from skill_mjx.transfer import sweep_ckpts

    dest = export_skills(run_dir, tmp_path / "skills")
    assert [p.name for p in sweep_ckpts(dest)] == ["0", "1"]
    for i in (0, 1):
        a, b = load_skills(run_dir / "points" / str(i))[0], load_skills(dest / "points" / str(i))[0]
        for x, y in zip(_leaves((a.policy, a.embedding, a.norm)), _leaves((b.policy, b.embedding, b.norm))):
            np.testing.assert_array_equal(x, y)
        assert (run_dir / "points" / str(i) / "eval.jsonl").read_text().count("\n") == 1


def test_sweep_resumed_from_its_checkpoints_equals_the_uninterrupted_sweep(tmp_path):
    """A sweep stopped at 3 chunks and resumed to 4 ends in the state, metrics and evaluations of one
    run straight to 4, bit for bit; a point whose newest checkpoint is missing (a kill mid-save) makes
    every point go on from the newest step they all hold; bad resumes are refused by name."""
    from skill_mjx.config import ConfigError
    from skill_mjx.sweep import resume_sweep, run_sweep

    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({
        "task": TASK, **{k: yaml.safe_load(v) for k, v in (o.split("=") for o in TINY)}, "eval_every": 2 * CHUNK,
        "checkpoint_every": CHUNK, "grid": {"alpha2": [0.0, 0.01], "seed": [0]}}))
    full, _, s_full = run_sweep(sweep, verbose=False, run_dir=str(tmp_path), overrides={"run_name": "full", "total_env_steps": 4 * CHUNK})
    cut, _, _ = run_sweep(sweep, verbose=False, run_dir=str(tmp_path), overrides={"run_name": "cut", "total_env_steps": 3 * CHUNK})
    assert checkpoint.list_checkpoints(full / "points" / "0") == [3 * CHUNK, 4 * CHUNK]  # periodic + final, two kept
    shutil.rmtree(checkpoint.checkpoint_dir(cut / "points" / "1") / str(3 * CHUNK))  # point 1 lost its newest
    with pytest.raises(ConfigError, match="cannot change alpha2 when resuming"):
        resume_sweep(cut, {"alpha2": 0.5})
    with pytest.raises(ConfigError, match="is not a sweep folder"):
        resume_sweep(cut / "points")
    with pytest.raises(ConfigError, match="raise total_env_steps"):
        resume_sweep(cut, {"total_env_steps": 2 * CHUNK}, verbose=False)
    _, summary, s_cut = resume_sweep(cut, {"total_env_steps": 4 * CHUNK}, verbose=False)  # on from 2 chunks
    assert [s["env_steps"] for s in summary] == [4 * CHUNK] * 2
    for a, b in zip(jax.tree.leaves(s_full), jax.tree.leaves(s_cut)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for i in (0, 1):
        for name, drop in (("metrics.jsonl", "env_steps_per_s"), ("eval.jsonl", None)):
            rows = [[{k: v for k, v in json.loads(x).items() if k != drop} for x in (d / "points" / str(i) / name).read_text().splitlines()]
                    for d in (full, cut)]
            assert rows[0] == rows[1] and len(rows[0]) == {"metrics.jsonl": 4, "eval.jsonl": 2}[name], (i, name)
    assert json.loads((cut / "points.json").read_text())[1]["env_steps"] == 4 * CHUNK
    res = cli_here("sweep", "--exp", str(sweep), "--resume", str(cut))
    assert res.returncode == 2 and "not both" in res.stderr


def test_sweep_carried_without_its_replay_resumes_elsewhere(tmp_path):
    """experiments/repro/carry.py: a fig4-style folder (a sweep's run folder, its skills export, a log) packed
    into parts, checked and unpacked elsewhere: the points' checkpoints come back as lean copies of the newest
    step they all hold, restoring the same networks, optimiser and counters over an empty replay; the export
    and logs byte for byte; the sweep resumes from there. Damaged parts and an existing destination are refused."""
    sys.path.insert(0, str(ROOT / "experiments" / "repro"))
    import carry
    from skill_mjx.export import export_skills
    from skill_mjx.sweep import resume_sweep, run_sweep
    from skill_mjx.train import restore_run

    src = tmp_path / "f4"
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({
        "task": TASK, **{k: yaml.safe_load(v) for k, v in (o.split("=") for o in TINY)}, "checkpoint_every": CHUNK,
        "grid": {"seed": [0, 1]}}))
    run_dir, _, _ = run_sweep(sweep, verbose=False, run_dir=str(src / "runs"), overrides={"run_name": "sw", "total_env_steps": 2 * CHUNK})
    export_skills(run_dir, src / "skills" / "sw")
    (src / "runs" / "xla-cache").mkdir()
    (src / "runs" / "xla-cache" / "big").write_bytes(b"x" * 1000)
    (src / "fig4-results.json").write_text('{"pretrain": {}}')
    manifest = carry.pack(src, tmp_path / "out", part_mib=0.05)
    assert len(manifest["parts"]) >= 2 and manifest["lean_steps"] == {"runs/sw/points/0": 2 * CHUNK, "runs/sw/points/1": 2 * CHUNK}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(["carry.json", *(e["file"] for e in manifest["parts"])])
    with pytest.raises(SystemExit, match="inside"):
        carry.pack(src, src / "out")
    new = carry.unpack(tmp_path / "out" / "carry.json", tmp_path / "elsewhere" / "f4")
    with pytest.raises(SystemExit, match="exists already"):
        carry.unpack(tmp_path / "out" / "carry.json", new)
    assert not (new / "runs" / "xla-cache").exists() and (new / "fig4-results.json").read_text() == '{"pretrain": {}}'
    mib = [0.0, 0.0]  # the points' kept and dropped array bytes, from their restored states
    for i in (0, 1):
        a, b = (d / "runs" / "sw" / "points" / str(i) for d in (src, new))
        assert checkpoint.list_checkpoints(b) == [2 * CHUNK] and checkpoint.read_meta(b, 2 * CHUNK)["lean"]
        for name in ("metrics.jsonl", "eval.jsonl", "point.json", "config.yaml"):
            assert (a / name).read_bytes() == (b / name).read_bytes(), name
        _, sa, _, _, _ = restore_run(a)
        _, sb, _, _, _ = restore_run(b)
        for x, y in zip(_leaves((sa.params, sa.target_q, sa.opt_state, sa.norm, sa.key, sa.updates)),
                        _leaves((sb.params, sb.target_q, sb.opt_state, sb.norm, sb.key, sb.updates))):
            np.testing.assert_array_equal(x, y)
        assert int(sb.replay.count) == 0 < int(sa.replay.count)
        for field, x in vars(sa).items():
            mib[field in checkpoint.LEAN_DROPPED] += sum(np.asarray(v).nbytes for v in jax.tree.leaves(x)) / 2**20
        ea, eb = (load_skills(d / "skills" / "sw" / "points" / str(i))[0] for d in (src, new))
        for x, y in zip(_leaves((ea.policy, ea.embedding)), _leaves((eb.policy, eb.embedding))):
            np.testing.assert_array_equal(x, y)
    assert [manifest["array_mib"][k] for k in ("kept", "dropped")] == pytest.approx(mib, rel=1e-9)
    _, summary, _ = resume_sweep(new / "runs" / "sw", {"total_env_steps": 3 * CHUNK}, verbose=False)
    assert [s["env_steps"] for s in summary] == [3 * CHUNK] * 2
    part = tmp_path / "out" / manifest["parts"][0]["file"]
    part.write_bytes(part.read_bytes()[:-1] + b"?")
    with pytest.raises(SystemExit, match="is damaged"):
        carry.unpack(tmp_path / "out" / "carry.json", tmp_path / "third")
    assert not (tmp_path / "third").exists()


def test_sweep_stopped_by_a_signal_saves_every_point_and_resumes(tmp_path, monkeypatch):
    """SIGINT/SIGTERM during a sweep (raised here, through the real handler, as chunk 2's metrics are
    written) at chunk 3: the sweep ends that chunk, saves every point there and returns, marked interrupted;
    SIGINT then evaluates the stopped policies (after the checkpoints), SIGTERM does not (the summary
    says which evaluation it holds: chunk 2's, eval_every). The stopped sweep resumes to its budget."""
    import signal

    from skill_mjx import sweep as sweep_mod
    from skill_mjx.sweep import resume_sweep, run_sweep

    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({
        "task": TASK, **{k: yaml.safe_load(v) for k, v in (o.split("=") for o in TINY)}, "eval_every": 2 * CHUNK,
        "checkpoint_every": 100 * CHUNK, "total_env_steps": 5 * CHUNK, "grid": {"alpha2": [0.0, 0.01], "seed": [0]}}))

    class SignalAt(sweep_mod.MetricsWriter):
        sig = None

        def write(self, record):
            super().write(record)
            if self.jsonl.name == "metrics.jsonl" and self.jsonl.parent.name == "0" and record["env_steps"] == 3 * CHUNK:
                signal.raise_signal(self.sig)

    monkeypatch.setattr(sweep_mod, "MetricsWriter", SignalAt)
    for sig in (signal.SIGINT, signal.SIGTERM):
        SignalAt.sig = sig
        before = signal.getsignal(sig)  # the default, or SIG_IGN in a shell's background job
        run_dir, summary, _ = run_sweep(sweep, verbose=False, run_dir=str(tmp_path), overrides={"run_name": sig.name})
        older = {"eval_env_steps": 2 * CHUNK} if sig == signal.SIGTERM else {}
        assert [{k: s.get(k) for k in ("env_steps", "interrupted", "time_limited", "eval_env_steps")} for s in summary] == [
            {"env_steps": 3 * CHUNK, "interrupted": True, "time_limited": None, "eval_env_steps": None, **older}] * 2
        assert json.loads((run_dir / "points.json").read_text()) == summary
        for i in (0, 1):
            d = run_dir / "points" / str(i)
            assert checkpoint.list_checkpoints(d) == [3 * CHUNK]
            assert [r["env_steps"] for r in map(json.loads, (d / "metrics.jsonl").read_text().splitlines())] == [CHUNK, 2 * CHUNK, 3 * CHUNK]
            evals = [r["env_steps"] for r in map(json.loads, (d / "eval.jsonl").read_text().splitlines())]
            assert evals == [2 * CHUNK] + ([3 * CHUNK] if sig == signal.SIGINT else []), (sig, evals)
        assert signal.getsignal(sig) == before  # the sweep's handler put back
    monkeypatch.setattr(sweep_mod, "MetricsWriter", sweep_mod.MetricsWriter.__mro__[1])
    _, summary, _ = resume_sweep(tmp_path / "SIGTERM", {}, verbose=False)  # on from chunk 3 to the budget's 5
    assert [(s["env_steps"], "interrupted" in s) for s in summary] == [(5 * CHUNK, False)] * 2
    assert checkpoint.list_checkpoints(tmp_path / "SIGTERM" / "points" / "1") == [3 * CHUNK, 5 * CHUNK]


def test_progress_line_says_time_left_at_the_rate_since_the_compile_chunk():
    """Time left = remaining steps at the wall-clock rate since the first report (hand values)."""
    import io

    from skill_mjx.metrics import Progress, duration

    clock = iter([50.0, 60.0, 80.0, 95.0])
    out = io.StringIO()
    p = Progress(1000, ("a",), stream=out, clock=lambda: next(clock))
    p.report(100, None, [1.0], [0.0])  # t = 50: the compile chunk
    # the chunks' own rate (20/s) leaves out evaluations and checkpoints; the wall clock does not
    p.report(200, 20.0, [1.0], [0.0])  # 100 steps in 10 s: 800 left -> 80 s
    p.report(400, 20.0, [1.0], [0.5], "eval success 0.50")  # 300 steps in 30 s: 600 left -> 60 s
    p.report(1000, 40.0, [1.0], [1.0])  # done: no time left shown
    assert out.getvalue().splitlines() == [
        "[ 10.0%] steps 100/1,000 | compiled, first chunk | return a=1.00 | success a=0.00",
        "[ 20.0%] steps 200/1,000 | 20 env steps/s, ~80 s left | return a=1.00 | success a=0.00",
        "[ 40.0%] steps 400/1,000 | 20 env steps/s, ~60 s left | return a=1.00 | success a=0.50 | eval success 0.50",
        "[100.0%] steps 1,000/1,000 | 40 env steps/s | return a=1.00 | success a=1.00",
    ]
    assert [duration(s) for s in (0.4, 89.4, 150, 3000, 5400, 11_100)] == [
        "~0 s", "~89 s", "~2 min", "~50 min", "~1 h 30 min", "~3 h 05 min"]


def test_evaluation_in_groups_equals_one_batch():
    """evaluation.make_evaluator's groups (one after another, `lax.map`: what it picks on the CPU for an arm
    evaluation as wide as the MJX CPU hang) give the same episodes as one vmapped batch: each env's reset key
    and z are the whole batch's (left-right: 2 tasks x 2 samples x 2 episodes, in 4 groups of 2); a count of
    groups that does not divide the episodes is named."""
    from skill_mjx import envs
    from skill_mjx.evaluation import make_evaluator
    from skill_mjx.learner import make_train_step

    cfg = tiny_config()
    env = envs.make(cfg.task)
    learner = make_train_step(cfg, env, donate=False)
    state = learner.init(jax.random.PRNGKey(0), hparams_from(cfg))
    key = jax.random.PRNGKey(5)
    run = lambda g: jax.jit(make_evaluator(learner.nets, env, 12, episodes=2, num_samples=2, groups=g))(  # noqa: E731
        state.params, state.norm, key)
    one, four = run(1), run(4)
    assert one["trajectories"].shape[:3] == (2, 4, 13)
    assert float(jnp.abs(one["trajectories"][:, :, 0] - one["trajectories"][:, :1, 0]).max()) > 0  # resets differ
    for k in one:
        np.testing.assert_allclose(four[k], one[k], rtol=1e-6, atol=1e-6, err_msg=k)
    with pytest.raises(ValueError, match="groups=3 must divide the evaluation's 8 episodes"):
        make_evaluator(learner.nets, env, 12, episodes=2, num_samples=2, groups=3)


def test_sweep_points_evaluated_one_at_a_time_equal_the_vmapped_evaluation():
    """sweep.points_evaluator: the sequential path (lax.map, taken on the CPU where an arm sweep's joint
    evaluation would be wide enough to hang MJX) stacks the same per-point results as the vmapped one,
    pytrees of extras, params and norm included, with the one key shared by every point."""
    from skill_mjx.sweep import points_evaluator

    def evaluate_one(ex, params, norm, key):
        noise = jax.random.normal(key, (2,))
        return {"success": ex["a"] * params["w"] + norm, "return": params["w"].sum() + noise}

    ex = {"a": jnp.arange(3.0)[:, None] * jnp.ones((3, 2))}
    params = {"w": jnp.arange(6.0).reshape(3, 2)}
    norm = jnp.array([0.5, -1.0, 2.0])[:, None]
    key = jax.random.PRNGKey(3)
    vm = points_evaluator(evaluate_one)(ex, params, norm, key)
    seq = points_evaluator(evaluate_one, sequential=True)(ex, params, norm, key)
    for k in ("success", "return"):
        np.testing.assert_allclose(seq[k], vm[k], rtol=1e-6)
    np.testing.assert_allclose(seq["success"][2], 2.0 * np.array([4.0, 5.0]) + 2.0)  # by hand: point 2

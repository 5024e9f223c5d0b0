"""Fault injection: kills at any moment, SIGTERM/SIGINT, corrupt checkpoints through the CLI,
non-finite physics/actions/losses, untrusted files, config fuzzing, a full disk.

docs/reliability.md maps every guarantee to the test here that proves it. The long kill campaign
is ``make soak`` (tests/soak.py, which this file shares its harness with).
Set SKILL_MJX_FAULT_SEED to replay the random kill moments of a failed run.
"""

from __future__ import annotations

import ast
import errno
import io
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

import soak
from helpers import ROOT, in_process_cli, subprocess_env
from skill_mjx import checkpoint, cli, config, envs, learner as learner_mod
from skill_mjx.config import Config, ConfigError
from skill_mjx.envs import VmapEnv
from skill_mjx.envs.scene import UnsafeSceneError, load_model
from skill_mjx.learner import hparams_from, make_train_step
from skill_mjx.metrics import read_jsonl

REF_CHUNKS = 12  # the reference run: 12 chunks of 100 env steps, a checkpoint after each, all kept
SEED = int(os.environ.get("SKILL_MJX_FAULT_SEED", random.SystemRandom().randrange(2**31)))


def one_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line, got {len(lines)}:\n{text}"
    return lines[0]


class Background:
    """Runs that go on beside the kill campaign (which is one process at a time), started at first use:
    the uninterrupted reference run, and one run each for SIGTERM and SIGINT, signalled after 2 chunks."""

    def __init__(self, root: Path):
        self.dir = root / "reference"
        self.proc = soak.Proc(soak.pretrain_args(self.dir, REF_CHUNKS, f"checkpoint_keep={REF_CHUNKS}"))
        # Every run here is the same program: once the reference printed its first chunk, its
        # programs are in the persistent compile cache, so the runs started after it (and the
        # campaign's) load them instead of compiling them side by side on a cold cache.
        self.proc.wait_progress(1)
        # eval_every past the run's end: no scheduled evaluation, so any evaluation is the stop's
        self.signalled = {sig: (root / sig.name, soak.Proc(soak.pretrain_args(root / sig.name, 50, "eval_every=100000")))
                          for sig in (signal.SIGTERM, signal.SIGINT)}
        self._watchers = [threading.Thread(target=self._stop_after, args=(sig, proc, 2), daemon=True)
                          for sig, (_, proc) in self.signalled.items()]
        for t in self._watchers:
            t.start()

    @staticmethod
    def _stop_after(sig, proc, chunks):
        if proc.wait_progress(chunks):
            proc.signal(sig)

    def wait(self) -> Path:
        """The reference run folder, once the run has finished."""
        rc = self.proc.finish()
        assert rc == 0, self.proc.describe()
        return self.dir

    def stop(self):
        for proc in [self.proc, *(p for _, p in self.signalled.values())]:
            if proc.alive():
                proc.popen.kill()
                proc.finish()


@pytest.fixture(scope="module")
def background(tmp_path_factory):
    runs = Background(tmp_path_factory.mktemp("background"))
    yield runs
    runs.stop()


@pytest.fixture(scope="module")
def reference(background):
    return background


@pytest.fixture(scope="module")
def target():
    """(config, abstract TrainState) of the tiny point-mass run, to restore checkpoints with."""
    return soak.restore_target(soak.tiny_config(Path("/nonexistent/x"), REF_CHUNKS))


def restore_step(run_dir, target, step):
    cfg, tgt = target
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return checkpoint.restore(run_dir, tgt, cfg, step=step)


# ============================================================== 1. kill at any moment


def test_sigkill_at_any_moment_resumes_and_matches_uninterrupted_run(tmp_path, background, target):
    """3 SIGKILLs (after a chunk, in a save, in start-up), a resume after each: nothing half-read,
    at most one checkpoint interval lost, and the end result bit-identical to the reference."""
    try:
        stats = soak.campaign(tmp_path, kills=3, chunks=REF_CHUNKS, seed=SEED, modes=["chunk", "save", "startup"],
                              target=target, log=print)
    except AssertionError as e:
        raise AssertionError(f"SKILL_MJX_FAULT_SEED={SEED}: {e}") from e
    assert stats["kills"] == 3 and stats["moments"]["save"] == 1, (SEED, stats)
    assert max(stats["lost_chunks"]) <= 1 and stats["restored"] >= 2, (SEED, stats)
    # every leaf of the state (params, targets, optimizer, replay, env state, keys, counters), bit for bit
    n = soak.assert_same_run(background.wait(), tmp_path / "interrupted", *target)
    print(f"seed {SEED}: {n} leaves equal; {json.dumps({k: v for k, v in stats.items() if k != 'events'})}")


def test_sigterm_and_sigint_save_and_exit_cleanly(background, target):
    """Each signal, sent after the 2nd chunk of a 50-chunk run, ends the running chunk, saves a checkpoint
    there, prints "stopped by signal" and exits 0; the metrics files end at that chunk. SIGINT then
    evaluates the stopped policy (one record in eval.jsonl at that chunk, not counted in the checkpoint);
    SIGTERM does not (the runs schedule no evaluation)."""
    for sig, (run, proc) in background.signalled.items():
        rc = proc.finish(600)
        assert rc == 0, proc.describe()
        stopped = [m for m in map(soak.STOPPED.match, proc.out) if m]
        assert len(stopped) == 1 and int(stopped[0].group(1)) == sig, proc.describe()
        chunk = int(stopped[0].group(2))
        assert 2 <= chunk < 50
        assert checkpoint.list_checkpoints(run)[-1] == chunk * soak.CHUNK
        _, meta = restore_step(run, target, chunk * soak.CHUNK)
        assert meta["extra"]["chunk"] == chunk
        assert len(read_jsonl(run / "metrics.jsonl")) == chunk
        evals = read_jsonl(run / "eval.jsonl") if (run / "eval.jsonl").exists() else []
        if sig == signal.SIGINT:
            assert [e["env_steps"] for e in evals] == [chunk * soak.CHUNK], evals
            assert len(evals[0]["success"]) == 2 and all(0 <= v <= 1 for v in evals[0]["success"]), evals
            assert any(line.startswith("final eval success ") for line in proc.out), proc.describe()
        else:
            assert evals == [], evals
        assert meta["extra"]["evals"] == 0  # the stop's evaluation comes after the checkpoint
        assert not [line for line in proc.err if line.strip()], proc.describe()


def test_stop_flags_nest_and_hand_on_signals_both_ways():
    """A script's StopFlag around a training loop's: a signal the outer one holds stops the inner loop at
    once (the inner takes it on at entry), one that comes while the inner is in force reaches the outer
    (a signal in a sweep's last chunk is not lost), and the handlers are the ones before, after."""
    from skill_mjx.train import StopFlag

    before = signal.getsignal(signal.SIGINT)
    with StopFlag() as outer:
        with StopFlag() as inner:
            assert inner.signal is None
            os.kill(os.getpid(), signal.SIGTERM)
            assert inner.signal == signal.SIGTERM and outer.signal is None
        assert outer.signal == signal.SIGTERM
    assert signal.getsignal(signal.SIGINT) is before
    with StopFlag() as outer:
        os.kill(os.getpid(), signal.SIGINT)
        with StopFlag() as inner:
            assert inner.signal == signal.SIGINT
        assert outer.signal == signal.SIGINT
    assert signal.getsignal(signal.SIGINT) is before


def test_torn_metrics_line_after_the_checkpoint_is_dropped_on_resume(tmp_path):
    """A kill in the middle of a metrics write can leave a half line; resuming keeps only whole records."""
    from skill_mjx.train import _cut_jsonl

    path = tmp_path / "metrics.jsonl"
    path.write_text('{"env_steps": 100}\n{"env_steps": 200}\n{"env_st')
    assert _cut_jsonl(path, 2) == [{"env_steps": 100}, {"env_steps": 200}]
    assert read_jsonl(path) == [{"env_steps": 100}, {"env_steps": 200}]


# ========================================================= 2. corrupt checkpoints, CLI


def _largest_array_file(run, step):
    files = checkpoint.read_meta(run, step)["files"]
    return checkpoint.checkpoint_dir(run) / str(step) / max(files, key=lambda f: files[f]["size"])


def _edit_meta(run, step, **changes):
    path = checkpoint.checkpoint_dir(run) / str(step) / "meta.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


def _truncate(run, step):
    f = _largest_array_file(run, step)
    os.truncate(f, f.stat().st_size // 2)


def _flip(run, step):
    f = _largest_array_file(run, step)
    data = bytearray(f.read_bytes())
    data[len(data) // 3] ^= 0x01
    f.write_bytes(bytes(data))


def _other_architecture(run, step):
    """Replace the checkpoint by a real one of a run with wider policy layers."""
    cfg, _ = soak.restore_target(soak.tiny_config(run, REF_CHUNKS))
    other = cfg.replace(policy_hidden=(64, 64))
    lrn = make_train_step(other, envs.make(other.task))
    abstract = jax.eval_shape(lambda: lrn.init(jax.random.PRNGKey(0), hparams_from(other)))
    zeros = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), abstract)
    meta = checkpoint.read_meta(run, step)
    checkpoint.save(run, step, zeros, other, extra=meta["extra"], keep=100)


CORRUPTIONS = [  # (damage, what the one-line warning must say), applied to the newest checkpoints in turn
    (_truncate, r"is corrupt \(array file arrays/\S+ is \d+ bytes, \d+ were written\)"),
    (_flip, r"is corrupt \(array file arrays/\S+ fails its checksum\)"),
    (lambda run, step: _largest_array_file(run, step).unlink(), r"is corrupt \(array file arrays/\S+ is missing\)"),
    (lambda run, step: _edit_meta(run, step, format_version=99), rf"has format version 99; this code reads version {checkpoint.FORMAT_VERSION}"),
    (_other_architecture, re.escape("was trained with policy_hidden=[64, 64], config has [32, 32]")),
]


def test_corrupt_checkpoints_fall_back_one_line_each_then_continue(tmp_path, reference, target):
    """Truncated, flipped, missing array, format version, other architecture: `--resume` names each
    problem in one stderr line, resumes from the newest valid checkpoint and finishes bit-exact."""
    run = tmp_path / "run"
    shutil.copytree(reference.wait(), run)
    steps = checkpoint.list_checkpoints(run)[::-1]  # newest first
    assert len(steps) == REF_CHUNKS
    for (damage, _), step in zip(CORRUPTIONS, steps):
        damage(run, step)
    fallback = steps[len(CORRUPTIONS)]
    rc, out, err = soak.run_cli(["pretrain", "--resume", "--run", str(run)])
    assert rc == 0, "\n".join(out + err)
    lines = [line for line in err if line.strip()]
    assert len(lines) == len(CORRUPTIONS), "\n".join(err)
    for line, (_, problem), step in zip(lines, CORRUPTIONS, steps):
        assert re.fullmatch(f"warning: checkpoint {step} {problem}; falling back to {fallback}", line), line
    assert f"from checkpoint {fallback} (chunk {fallback // soak.CHUNK})" in "\n".join(out)
    print("\n".join(lines))
    soak.assert_same_run(reference.dir, run, *target)


def test_no_valid_checkpoint_is_a_one_line_error_and_changes_nothing(tmp_path, reference):
    run = tmp_path / "run"
    shutil.copytree(reference.wait(), run)
    for step in checkpoint.list_checkpoints(run):
        _edit_meta(run, step, format_version=0)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    rc, out, err = in_process_cli("pretrain", "--resume", "--run", str(run))
    assert rc == 2
    line = one_line(err)
    last = REF_CHUNKS * soak.CHUNK
    assert line == (f"error: checkpoint {last} at {run / 'checkpoints' / str(last)} has format version 0; this code reads "
                    f"version {checkpoint.FORMAT_VERSION} (and {REF_CHUNKS - 1} older checkpoint(s) failed too)"), line
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


# ================================================================ 3. non-finite values

AXIS = "envs"
E, ITERS, CHUNKS = 4, 20, 3


class NamedVmapEnv(VmapEnv):
    """Test-only hook: the batch axis gets a name (so an env knows its index), and the actions of
    chosen (env, step-in-episode) pairs are replaced by NaN before the wrapped env sees them."""

    bad_action = None  # [E, episode_length] bool

    def reset(self, key):
        return jax.vmap(self.env.reset, axis_name=AXIS)(jax.random.split(key, self.num_envs))

    def step(self, state, action):
        hit = jnp.asarray(self.bad_action)[jnp.arange(self.num_envs), state.info["steps"]]
        return jax.vmap(self.env.step, axis_name=AXIS)(state, jnp.where(hit[:, None], jnp.nan, action))


class FaultyPointMass:
    """A registered point mass whose physics goes non-finite for chosen (env, step-in-episode) pairs:
    NaN qpos where `bad_qpos`, +inf qvel where `bad_qvel` (and the observation computed from them)."""

    def __init__(self, base, bad_qpos, bad_qvel):
        self.base, self.bad_qpos, self.bad_qvel = base, jnp.asarray(bad_qpos), jnp.asarray(bad_qvel)

    def __getattr__(self, item):
        return getattr(self.base, item)

    def reset(self, key, task=None):
        return self.base.reset(key, task)

    def step(self, state, action):
        nxt = self.base.step(state, action)
        i, s = jax.lax.axis_index(AXIS), state.info["steps"]
        d = nxt.pipeline_state
        d = d.replace(qpos=jnp.where(self.bad_qpos[i, s], jnp.nan, d.qpos),
                      qvel=jnp.where(self.bad_qvel[i, s], jnp.inf, d.qvel))
        return nxt.replace(pipeline_state=d, obs=self.base._obs(d))


def _schedule(length):
    bad = {k: np.zeros((E, length), bool) for k in ("qpos", "qvel", "action")}
    bad["qpos"][1, 10] = True  # env 1: NaN position at step 10 of every episode
    bad["qvel"][2, [20, 45]] = True  # env 2: infinite velocity at steps 20 and 45 (45 is never reached)
    bad["action"][3, 5] = True  # env 3: NaN action at step 5; env 0 stays clean
    return bad


def _expected(bad, length, iterations):
    """Per iteration and env: (non-finite event, step-in-episode before the step), by replaying the auto-reset."""
    any_bad = bad["qpos"] | bad["qvel"] | bad["action"]
    s = np.zeros(E, int)
    events, steps = np.zeros((iterations, E), bool), np.zeros((iterations, E), int)
    for t in range(iterations):
        steps[t] = s
        events[t] = any_bad[np.arange(E), s]
        s = np.where(events[t] | (s + 1 >= length), 0, s + 1)
    return events, steps


def _finite_everywhere(tree) -> list[str]:
    flat = jax.tree_util.tree_flatten_with_path(jax.device_get(tree))[0]
    return [jax.tree_util.keystr(p) for p, x in flat
            if np.issubdtype(np.asarray(x).dtype, np.inexact) and not np.all(np.isfinite(x))]


@pytest.fixture(scope="module")
def faulty_run():
    cfg = Config(task="pointmass-leftright", num_envs=E, batch_size=8, seq_len=4, history=2, chunk_iters=ITERS,
                 learning_starts=40, replay_capacity=2000, policy_hidden=(32, 32), q_hidden=(32, 32),
                 inference_hidden=(32, 32))
    base = envs.make(cfg.task)
    bad = _schedule(base.episode_length)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(learner_mod, "VmapEnv", type("Hook", (NamedVmapEnv,), {"bad_action": bad["action"]}))
        lrn = make_train_step(cfg, FaultyPointMass(base, bad["qpos"], bad["qvel"]), donate=False)
    ts = lrn.init(jax.random.PRNGKey(0), hparams_from(cfg))
    chunks = []
    for _ in range(CHUNKS):
        ts, m = lrn.step(ts)
        chunks.append(jax.device_get(m))
    events, steps = _expected(bad, base.episode_length, CHUNKS * ITERS)
    return dict(learner=lrn, state=ts, metrics=chunks, events=events, steps=steps)


def test_nonfinite_state_and_action_reset_the_env_are_masked_and_counted(faulty_run):
    ts, events, steps = faulty_run["state"], faulty_run["events"], faulty_run["steps"]
    T = CHUNKS * ITERS
    assert events.sum(0).tolist() == [0, 5, 2, 10]  # env 1 every 11 steps, env 2 twice, env 3 every 6 steps
    # the chunk metric counts every event exactly
    per_chunk = events.reshape(CHUNKS, ITERS, E).sum((1, 2))
    assert [float(m["nonfinite"]) for m in faulty_run["metrics"]] == per_chunk.tolist()
    data = jax.device_get(ts.replay.rows())
    # masked in replay: valid 0 exactly there, episode boundary, no terminal, no reward
    np.testing.assert_array_equal(data.valid[:T], 1.0 - events)
    assert np.all(data.boundary[:T][events] == 1.0) and np.all(data.terminal[:T][events] == 0.0)
    assert np.all(data.reward[:T][events] == 0.0)
    # the env was reset: the next step is step 0 of a new episode, starting near the origin
    np.testing.assert_array_equal(data.ep_step[:T], steps)
    after = np.roll(events, 1, axis=0)
    after[0] = False
    assert np.all(data.ep_step[:T][after] == 0) and np.max(np.abs(data.obs[:T][after][:, :2])) < 0.05
    # no non-finite value anywhere: replay, params, targets, optimizer state, statistics, env state
    assert _finite_everywhere(ts) == []
    # the masked events never reached a loss: no update was skipped, and learning went on
    assert int(ts.updates) > 0
    assert all(float(m["learner/skipped_updates"]) == 0.0 for m in faulty_run["metrics"])
    print(f"{int(events.sum())} non-finite events in {events.size} env steps: all reset, masked and counted; "
          f"{int(ts.updates)} updates, none skipped")


def test_nonfinite_loss_from_data_skips_the_update_and_is_counted(faulty_run):
    """NaN rewards in replay (data, not hyperparameters): every update whose batch holds one is
    skipped and counted; parameters and optimizer state stay finite."""
    lrn, ts = faulty_run["learner"], faulty_run["state"]
    rows = ts.replay.rows()
    poisoned = ts.replace(replay=ts.replay.with_rows(rows.replace(reward=jnp.where(rows.valid > 0, jnp.nan, rows.reward))))
    after, m = lrn.step(poisoned)
    skipped, ready = float(m["learner/skipped_updates"]), float(m["learner/ready_frac"]) * ITERS
    assert ready == ITERS and skipped > 0.5, m  # most batches hold an old (poisoned) row
    assert int(after.updates) - int(ts.updates) == round(ready * (1.0 - skipped))
    assert _finite_everywhere((after.params, after.target_q, after.opt_state)) == []
    assert int(after.updates) - int(ts.updates) < ITERS
    print(f"NaN rewards in replay: {round(skipped * ITERS)} of {ITERS} updates skipped and counted")


# =============================================================== 4. untrusted files


def test_scene_escaping_a_user_scene_folder_is_refused(tmp_path):
    """Through the loader's user folder (load_model(name, root)): a name or a symlink that leaves the
    folder (test_envs.py covers includes and asset paths in check_scene)."""
    root = tmp_path / "scenes"
    root.mkdir()
    (tmp_path / "outside.xml").write_text("<mujoco><worldbody/></mujoco>")
    (root / "link.xml").symlink_to(tmp_path / "outside.xml")
    with pytest.raises(UnsafeSceneError, match="lies outside its folder"):
        load_model("../outside.xml", str(root))
    with pytest.raises(UnsafeSceneError, match="lies outside its folder"):
        load_model("link.xml", str(root))


def test_experiment_files_are_data_only(tmp_path):
    marker = tmp_path / "pwned"
    tags = [f"!!python/object/apply:os.system ['touch {marker}']", f"!!python/object/new:os.system ['touch {marker}']",
            "!!python/name:os.system", "!!python/object:skill_mjx.config.Config {}"]
    runs = tmp_path / "runs"
    for i, tag in enumerate(tags):
        for text in (tag, f"seed: {tag}"):
            path = tmp_path / f"evil{i}.yaml"
            path.write_text(text)
            with pytest.raises(ConfigError, match="cannot parse .*could not determine a constructor for the tag"):
                config.load(path)
            rc, _, err = in_process_cli("pretrain", "--config", str(path), f"run_dir={runs}")
            assert rc == 2 and "could not determine a constructor" in one_line(err)
    assert not marker.exists() and not runs.exists()
    toml = tmp_path / "ok.toml"
    toml.write_text('task = "pointmass-leftright"\nseed = 3\npolicy_hidden = [16, 16]\nalpha2 = 1e-3\n')
    assert config.load(toml) == Config(task="pointmass-leftright", seed=3, policy_hidden=(16, 16), alpha2=1e-3)


def test_a_run_folders_config_is_data_only_too(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("!!python/object/apply:os.system ['true']")
    rc, _, err = in_process_cli("pretrain", "--resume", "--run", str(run))
    assert rc == 2 and "could not determine a constructor" in one_line(err)


FORBIDDEN_MODULES = {"pickle", "cPickle", "_pickle", "cloudpickle", "dill", "marshal", "shelve", "joblib"}


def test_no_pickle_eval_or_exec_in_the_package():
    """AST scan of src/skill_mjx: no pickle-family import or name, no eval/exec/compile/__import__,
    no np.load(allow_pickle=True), no yaml loader but safe_load."""
    problems = []
    for path in sorted((ROOT / "src" / "skill_mjx").rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        rel = path.relative_to(ROOT)
        for node in ast.walk(tree):
            where = f"{rel}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, ast.Import):
                problems += [f"{where} imports {a.name}" for a in node.names if a.name.split(".")[0] in FORBIDDEN_MODULES]
            elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in FORBIDDEN_MODULES:
                problems.append(f"{where} imports from {node.module}")
            elif isinstance(node, (ast.Name, ast.Attribute)):
                name = node.id if isinstance(node, ast.Name) else node.attr
                if re.search(r"pickle|dill", name, re.I) or name in ("unsafe_load", "full_load", "UnsafeLoader", "FullLoader"):
                    problems.append(f"{where} uses {name}")
                if isinstance(node, ast.Attribute) and name in ("load", "load_all") and \
                        isinstance(node.value, ast.Name) and node.value.id == "yaml":
                    problems.append(f"{where} calls yaml.{name} (use yaml.safe_load)")
            elif isinstance(node, ast.Call):
                if isinstance(node.func, ast.Name) and node.func.id in ("eval", "exec", "compile", "__import__"):
                    problems.append(f"{where} calls {node.func.id}()")
                for kw in node.keywords:
                    if kw.arg == "allow_pickle" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                        problems.append(f"{where} passes allow_pickle={ast.unparse(kw.value)}")
    assert problems == []


# ================================================================= 5. config fuzzing

NAMES = sorted(config.FIELDS)
HINTS = config._HINTS
_file_scalar = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.integers(-3, 3000),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(-1.0, 2.0), st.text(max_size=12),
    st.sampled_from(["gaussian", "bernoulli", "taskid", "polyak", "copy", "per_draw", "every_step",
                     "pointmass-leftright", "1e-4", "[32, 32]", "true", "-1", "nan", "inf", "1e999"]),
    st.binary(max_size=4), st.dates(),
    st.sampled_from([10**400, -(10**400), 2**31, 2**63, "1" * 400, "1" * 5000, "[" * 2000]),
)
# An integer of 5000 digits has no str() (Python's 4300-digit limit); only the Python API can be handed one.
_any_scalar = st.one_of(_file_scalar, st.builds(lambda: 10**5000))


def _values(scalar):
    return st.one_of(scalar, st.lists(st.one_of(st.integers(-3, 300), scalar), max_size=4),
                     st.dictionaries(st.text(max_size=4), scalar, max_size=2))


_any_value, _file_value = _values(_any_scalar), _values(_file_scalar)


def _plausible(name):
    """Values of the right kind, mostly in range, so that valid configs come up too."""
    hint = HINTS[name]
    if hint is bool:
        return st.booleans()
    if hint is int:
        return st.integers(-2, 3000)
    if hint is float:
        return st.one_of(st.floats(-0.5, 1.5), st.sampled_from([0.0, 1e-4, 0.5, 0.99, 1.0]))
    if hint is str:
        return st.sampled_from(sorted({"", "runs", "x", *config._CHOICES.get(name, ())}))
    return st.lists(st.integers(-1, 64), max_size=3)


@st.composite
def config_dicts(draw, values=_any_value):
    out = {}
    for _ in range(draw(st.integers(0, 6))):
        if draw(st.integers(0, 9)) == 0:
            key = draw(st.one_of(st.text(max_size=12), st.integers(), st.none()))
        else:
            key = draw(st.sampled_from(NAMES))
        out[key] = draw(_plausible(key) if key in config.FIELDS and draw(st.integers(0, 3)) else values)
    return out


def _config_or_config_error(make):
    """`make()` returns a Config or raises a one-line ConfigError; any other exception fails the test."""
    try:
        cfg = make()
    except ConfigError as e:
        assert len(str(e).splitlines()) == 1 and str(e).strip(), repr(str(e))
        return None
    assert isinstance(cfg, Config)
    assert config.from_dict(cfg.to_dict()) == cfg  # a valid config survives its own dict form
    return cfg


# The examples come from the hypothesis profile that conftest.py loads: "ci" (the default) draws the same
# examples every run, so a CI run cannot fail on a draw the previous run did not make;
# HYPOTHESIS_PROFILE=explore draws new random ones each run (`make fuzz`), to look for new failures.
FUZZ = settings(deadline=None, database=None, suppress_health_check=list(HealthCheck))


@settings(FUZZ, max_examples=400)
@given(values=st.one_of(config_dicts(), _any_value))
def test_fuzz_from_dict(values):
    _config_or_config_error(lambda: config.from_dict(values))


def _render(value) -> str:
    """A value as it could be typed after ``key=``."""
    try:
        if isinstance(value, (list, dict)) or value is None or isinstance(value, bool):
            return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()
        return str(value)
    except ValueError:  # an integer beyond 4300 digits has no str(); type it anyway
        return "1" * 5000


override_items = st.one_of(
    st.builds(lambda k, v: f"{k}={_render(v)}", st.sampled_from(NAMES), st.one_of(_any_value, st.text(max_size=20))),
    st.builds(lambda k, v: f"{k}={v}", st.text(max_size=10), st.text(max_size=10)),
    st.text(max_size=20),
)


@settings(FUZZ, max_examples=400)
@given(items=st.lists(override_items, max_size=5))
def test_fuzz_overrides(items):
    _config_or_config_error(lambda: config.from_dict(config.parse_overrides(items)))


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return _render(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))


file_texts = st.one_of(
    config_dicts(_file_value).map(lambda d: ("yaml", yaml.safe_dump(d))),
    config_dicts(_file_value).map(lambda d: ("toml", "".join(f"{json.dumps(str(k))} = {_toml_value(v if v is not None else '')}\n"
                                                  for k, v in d.items() if not isinstance(v, dict)))),
    st.tuples(st.sampled_from(["yaml", "toml", "yml", "json", "txt"]), st.text(max_size=80)),
    st.tuples(st.sampled_from(["yaml", "toml"]), st.binary(max_size=40).map(lambda b: b.decode("latin-1"))),
    st.tuples(st.just("yaml"), st.sampled_from(["[" * 3000, "a: " + "1" * 5000, "- !!python/name:os.system",
                                                 "&a [*a]", "? [1, 2]\n: 3", "seed: !!binary AAAA"])),
)


@settings(FUZZ, max_examples=200)
@given(file=file_texts, raw=st.booleans())
def test_fuzz_experiment_files(file, raw):
    suffix, text = file
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"exp.{suffix}"
        path.write_bytes(text.encode("latin-1", "replace") if raw else text.encode("utf-8", "surrogatepass"))
        cfg = _config_or_config_error(lambda: config.load(path))
        if cfg is not None:  # a valid file also loads as the YAML dump of its result
            path = Path(d) / "again.yaml"
            path.write_text(yaml.safe_dump(cfg.to_dict()))
            assert config.load(path) == cfg


# --- the CLI: invalid input of every kind -> exit 2, one line, no run folder


bad_override = st.one_of(
    st.builds(lambda k: f"{k}=1", st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=10).filter(
        lambda k: k not in config.FIELDS)),  # unknown key
    st.builds(lambda k, v: f"{k}={v}", st.sampled_from([n for n in NAMES if HINTS[n] is int]),
              st.sampled_from(["many", "1.5", "[1]", "true", "-5", "2147483648", "{a: 1}", "!!python/name:os.system"])),
    st.builds(lambda k, v: f"{k}={v}", st.sampled_from([n for n in NAMES if HINTS[n] is float]),
              st.sampled_from(["fast", "-1", "nan", "inf", "1e999", "[0.1]", "1" * 400])),
    st.builds(lambda k, v: f"{k}={v}", st.sampled_from(["embedding", "target_update", "trace_z_ratio"]), st.text(max_size=8)),
    st.builds(lambda k, v: f"{k}={v}", st.sampled_from(["policy_hidden", "q_hidden", "inference_hidden"]),
              st.sampled_from(["[]", "[0]", "[-3, 4]", "32", "[1.5]", "[a]"])),
    st.sampled_from(["noequals", "=3", "gamma=1.0", "tau=0", "seq_len=500", "replay_capacity=8", "normalize_obs=maybe"]),
)


@st.composite
def invalid_argv(draw):
    task = draw(st.one_of(st.just("pointmass-leftright"), st.just("pointmass"), st.sampled_from(["pointmas", "arm", ""])))
    overrides = draw(st.lists(st.one_of(bad_override, override_items), min_size=0, max_size=3))
    overrides.insert(draw(st.integers(0, len(overrides))), draw(bad_override))
    return ["pretrain", "--task", task, *overrides]


def _is_invalid(argv) -> bool:
    task, overrides = argv[2], argv[3:]
    try:
        cfg = cli._config_for(task, None, overrides)
        envs.for_config(cfg)  # the task and its options (place_scale: the arm tasks only)
    except (ConfigError, envs.UnknownTaskError, envs.TaskOptionError):
        return True
    return False


@settings(FUZZ, max_examples=150)
@given(argv=invalid_argv())
# found by this test in a CI run of session 34: an argument holding U+0085 (NEL), a line break to
# str.splitlines(), split argparse's one-line error in two (cli.single_line escapes line breaks now)
@example(argv=["pretrain", "--task", "pointmass-leftright", "_=1", "-\x85"])
@example(argv=["pretrain", "--task", "pointmass-leftright", "bad\u2028key=1"])
def test_fuzz_cli_invalid_input_in_process(argv):
    assume(_is_invalid(argv))
    with tempfile.TemporaryDirectory() as d:
        runs = Path(d) / "runs"
        rc, out, err = in_process_cli(*argv, f"run_dir={runs}")
        assert rc == 2 and one_line(err).startswith("error: ") and not runs.exists(), (argv, out, err)


def test_cli_checkpoint_warning_stays_one_line(monkeypatch):
    """A checkpoint warning quoting user input with a line-break character (a folder name holding
    U+0085 or a newline) is printed as one `warning:` line, escaped as the CLI's errors are."""
    def warn_and_finish(args):
        warnings.warn(checkpoint.CheckpointWarning(f"checkpoint 120 of {args.run} is corrupt; falling back to 100"))
        return 0

    monkeypatch.setattr(cli, "cmd_export", warn_and_finish)
    rc, _, err = in_process_cli("export", "--run", "runs/a\x85b\nc", "--to", "out")
    assert rc == 0 and err.splitlines() == [r"warning: checkpoint 120 of runs/a\x85b\nc is corrupt; falling back to 100"], err


@settings(FUZZ, max_examples=1)
@given(argv=invalid_argv().filter(_is_invalid))
def test_fuzz_cli_invalid_input_end_to_end(argv, tmp_path_factory):
    """Three real processes, run side by side: exit status 2, exactly one stderr line, no run folder.
    A generated command line (the in-process fuzz above runs 150), a YAML file with a python tag,
    and a user scene folder whose scene includes a file outside it (SKILL_MJX_ENVS_XML)."""
    tmp = tmp_path_factory.mktemp("e2e")
    (tmp / "evil.yaml").write_text(f"seed: !!python/object/apply:os.system ['touch {tmp / 'pwned'}']\n")
    scenes = tmp / "scenes"
    scenes.mkdir()
    (tmp / "secret.xml").write_text("<mujoco/>")
    (scenes / "pointmass.xml").write_text('<mujoco><include file="../secret.xml"/></mujoco>')
    cases = [
        (argv, {}, None),
        (["pretrain", "--task", "pointmass-leftright", "--config", str(tmp / "evil.yaml")], {}, "could not determine a constructor"),
        (["pretrain", "--task", "pointmass-leftright"], {"SKILL_MJX_ENVS_XML": str(scenes)}, "points outside"),
    ]
    procs = []
    for i, (argv, env, _) in enumerate(cases):
        runs = tmp / f"runs{i}"
        env = dict(subprocess_env(), **env)
        procs.append((runs, subprocess.Popen([sys.executable, "-m", "skill_mjx", *argv, f"run_dir={runs}"], cwd=ROOT,
                                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)))
    for (argv, _, message), (runs, p) in zip(cases, procs):
        out, err = p.communicate(timeout=300)
        assert p.returncode == 2, (argv, out, err)
        line = one_line(err)
        assert line.startswith("error: ") and (message is None or message in line), (argv, line)
        assert not runs.exists(), argv
    assert not (tmp / "pwned").exists()


def test_resume_rejects_invalid_overrides_and_leaves_the_run_alone(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    text = yaml.safe_dump(Config(task="pointmass-leftright").to_dict())
    (run / "config.yaml").write_text(text)
    for overrides, message in [(["seq_len=3"], "cannot change seq_len when resuming"),
                               (["total_env_steps=-5"], "total_env_steps must be > 0"),
                               (["checkpoint_keep=many"], "checkpoint_keep must be an integer"),
                               (["total_env_steps"], "is not key=value")]:
        rc, _, err = in_process_cli("pretrain", "--resume", "--run", str(run), *overrides)
        assert rc == 2 and message in one_line(err), err
        assert sorted(p.name for p in run.iterdir()) == ["config.yaml"] and (run / "config.yaml").read_text() == text


# ===================================================================== 6. out of disk


def _enospc_on_save(monkeypatch, n: int):
    """The n-th checkpoint save writes half of its arrays, then fails for lack of space."""
    real, calls = checkpoint._write_arrays, [0]

    def write(path, arrays):
        calls[0] += 1
        if calls[0] == n:
            real(path, dict(list(arrays.items())[: len(arrays) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, arrays)

    monkeypatch.setattr(checkpoint, "_write_arrays", write)


def _check_stopped_on_full_disk(run, target, err, failed_chunk):
    line = one_line(err)
    kept = checkpoint.list_checkpoints(run)
    assert kept == [c * soak.CHUNK for c in range(1, failed_chunk)][-3:], kept
    assert line == (f"error: could not save checkpoint {failed_chunk * soak.CHUNK} in {run / 'checkpoints'} "
                    f"(no space left on device); training stopped after chunk {failed_chunk}; "
                    f"newest intact checkpoint: {kept[-1] if kept else 'none'}"), line
    for step in kept:
        restore_step(run, target, step)  # intact, every check passes
    # A save that died on a full disk may leave a .tmp-* folder behind (on a really full disk
    # orbax's abandoned background writes can land after the clean-up); it is never listed
    # as a checkpoint (checked by `kept` above) and the next save removes it.
    assert all(p.name.startswith(".tmp-") for p in (run / "checkpoints").iterdir() if not p.name.isdigit())
    assert len(read_jsonl(run / "metrics.jsonl")) == failed_chunk  # stopped: no chunk after the failed save


def test_full_disk_during_a_save_keeps_the_previous_checkpoint_and_stops(tmp_path, monkeypatch, target):
    """Our writer fails with ENOSPC half-way through the 2nd save (an OSError)."""
    _enospc_on_save(monkeypatch, 2)
    run = tmp_path / "run"
    rc, _, err = in_process_cli(*soak.pretrain_args(run, 6, "eval_every=0"))
    assert rc == 2
    _check_stopped_on_full_disk(run, target, err, failed_chunk=2)


@pytest.fixture
def tiny_disk(tmp_path):
    """A real 600 KiB tmpfs (root with mount rights only; else skipped): about two checkpoints fit."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if shutil.which("mount") is None or os.geteuid() != 0 or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(mnt)], capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_really_full_disk_is_one_line_through_the_cli(tiny_disk, target):
    """A real ENOSPC, in a real process: tensorstore's error (a ValueError, not an OSError), orbax's logged
    traceback and the late callbacks of its abandoned writes must all end as the one error line."""
    run = tiny_disk / "run"
    rc, out, err = soak.run_cli(soak.pretrain_args(run, 8, "eval_every=0"))
    assert rc == 2, "\n".join(out + err)
    err = "\n".join(err)
    failed = int(re.search(r"training stopped after chunk (\d+)", one_line(err)).group(1))
    _check_stopped_on_full_disk(run, target, err, failed)


def test_closed_loop_echoes_are_dropped_and_everything_else_kept():
    """The filter of the stderr held during a save: only tracebacks ending in the closed-loop error go."""
    from skill_mjx.train import _without_closed_loop_echoes

    echo = ("Traceback (most recent call last):\n  File \"base_events.py\", line 806, in call_soon_threadsafe\n"
            "    self._check_closed()\nRuntimeError: Event loop is closed\n")
    other = "Traceback (most recent call last):\n  File \"x.py\", line 1, in f\nValueError: a real error\n"
    text = "warning: one\n" + echo + other + echo + "last line\n"
    assert _without_closed_loop_echoes(text) == "warning: one\n" + other + "last line\n"
    assert _without_closed_loop_echoes("Traceback (most recent call last):\n  cut short") == \
        "Traceback (most recent call last):\n  cut short"  # an unfinished traceback is kept
    # after a failed save the threads' echoes interleave mid-line (seen in CI's full-disk test)
    from skill_mjx.train import _without_echo_fragments

    mixed = ("Traceback (most recent call last):\n    self._check_closed()self._check_closed()\n"
             "RuntimeError:     raise RuntimeError('Event loop is closed')Event loop is closed\n"
             '  File "/usr/lib/python3.11/asyncio/base_events.py", line 519, in _check_closed\n'
             "warning: kept\n")
    assert _without_echo_fragments(mixed) == "warning: kept\n"
    # the exception's name and its ": " split apart by another thread's piece (seen in a full-disk run)
    split = ("RuntimeErrorTraceback (most recent call last):\n    self._check_closed(): \n"
             "RuntimeError    raise RuntimeError('Event loop is closed')\n: Event loop is closed\nerror: kept: yes\n")
    assert _without_echo_fragments(split) == "error: kept: yes\n"


def test_echo_filter_assembles_lines_per_thread():
    """After a failed save sys.stderr is an `_EchoFilter`: a writer thread's echo pieces, interleaved
    with the main thread's error line, are dropped and the error line arrives whole."""
    import threading

    from skill_mjx.train import _EchoFilter

    sink = io.StringIO()
    f = _EchoFilter(sink)

    import queue

    todo, done = queue.Queue(), queue.Queue()

    def writer():  # ONE other thread (as orbax's writer), writing its pieces when told
        while (text := todo.get()) is not None:
            f.write(text)
            done.put(None)

    t = threading.Thread(target=writer)
    t.start()

    def other(text):
        todo.put(text)
        done.get()

    f.write("error: could not save")
    other("RuntimeError")
    f.write(" checkpoint 400\n")
    other(": Event loop is closed\n")
    other("    self._check_closed()\n")
    f.write("warning: kept\n")
    todo.put(None)
    t.join()
    assert sink.getvalue() == "error: could not save checkpoint 400\nwarning: kept\n"

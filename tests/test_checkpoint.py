"""Checkpoints: bit-exact round trip and resume, atomic saves (also under SIGKILL),
config and structure mismatches named, every kind of corruption caught with a
fallback to the older valid checkpoint."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import jax
import numpy as np
import pytest

import fast_pointmass
from skill_mjx import checkpoint as ck
from skill_mjx import envs
from skill_mjx.checkpoint import CheckpointError, CheckpointWarning, IncompatibleCheckpointError
from skill_mjx.config import Config
from skill_mjx.learner import hparams_from, make_train_step

# Same sizes and env as test_learner (the point mass's pure-JAX twin, tests/fast_pointmass.py), so the
# persistent compile cache is shared; the MJX state's round trip is test_mjx_state_round_trip_is_bit_exact.
TINY = dict(task=fast_pointmass.NAME, num_envs=4, batch_size=8, seq_len=4, history=2, chunk_iters=20,
            learning_starts=40, replay_capacity=2000, policy_hidden=(32, 32), q_hidden=(32, 32),
            inference_hidden=(32, 32), updates_per_iter=2)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A learner, states after 1 and 2 chunks, and a run folder holding them as checkpoints 100 and 120."""
    cfg = Config(**TINY)
    learner = make_train_step(cfg, envs.make(cfg.task), donate=False)
    ts1, _ = learner.step(learner.init(jax.random.PRNGKey(0), hparams_from(cfg)))
    ts2, _ = learner.step(ts1)
    template = tmp_path_factory.mktemp("template")
    ck.save(template, 100, ts1, cfg, extra={"history_len": 1})
    ck.save(template, 120, ts2, cfg, extra={"history_len": 2})
    return dict(cfg=cfg, learner=learner, ts1=ts1, ts2=ts2, target=jax.eval_shape(lambda: ts2), template=template)


@pytest.fixture
def run(world, tmp_path):
    """A fresh copy of the template run folder for one test to damage."""
    shutil.copytree(world["template"], tmp_path / "run")
    return tmp_path / "run"


def assert_same(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b) and len(la) == len(lb)
    for x, y in zip(la, lb):
        assert np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(np.asarray(x), np.asarray(y))


def array_file(run, step=120):
    """The largest array data file of checkpoint `step` (it holds the replay contents)."""
    files = ck.read_meta(run, step)["files"]
    return ck.checkpoint_dir(run) / str(step) / max(files, key=lambda f: files[f]["size"])


# ------------------------------------------------------------------ round trip


def test_round_trip_is_bit_exact_and_resumes_bit_exact(world, run):
    state, meta = ck.restore(run, world["target"], world["cfg"])
    assert meta["step"] == 120 and meta["extra"] == {"history_len": 2} and meta["config"] == world["cfg"].to_dict()
    assert meta["format_version"] == ck.FORMAT_VERSION and meta["signature"] == ck.signature(world["cfg"])
    assert_same(state, world["ts2"])
    assert state.key.dtype == np.uint32 and state.replay.rows().task.dtype == np.int32
    # Continuing from the restored state gives the same numbers as never stopping.
    resumed, _ = world["learner"].step(state)
    uninterrupted, _ = world["learner"].step(world["ts2"])
    assert_same(resumed, uninterrupted)
    old, meta = ck.restore(run, world["target"], world["cfg"], step=100)
    assert meta["step"] == 100
    assert_same(old, world["ts1"])


def test_lean_copy_keeps_the_learner_and_takes_the_rest_from_fill(world, run, tmp_path):
    """A lean copy (no replay, env states, acting state) restores the learner's leaves bit-exact and the
    dropped ones from `fill`; without fill it is refused by name; its kept arrays are checksummed; it is a
    fraction of the whole; a train state continues from it, learning once the empty replay refills."""
    lean_dir = tmp_path / "lean"
    ck.save_lean_copy(run, lean_dir)
    assert ck.list_checkpoints(lean_dir) == [120] and ck.read_meta(lean_dir, 120)["lean"] and "lean" not in ck.read_meta(run, 120)
    size = lambda d: sum(f.stat().st_size for f in d.rglob("*") if f.is_file())  # noqa: E731
    assert size(ck.checkpoint_dir(lean_dir) / "120") < size(ck.checkpoint_dir(run) / "120")
    meta = ck.read_meta(lean_dir, 120)
    assert {leaf["path"].split(".")[1].split("[")[0] for leaf in meta["leaves"] if leaf.get("dropped")} == set(ck.LEAN_DROPPED)
    fresh = world["learner"].init(jax.random.PRNGKey(5), hparams_from(world["cfg"]))
    state, meta = ck.restore(lean_dir, world["target"], world["cfg"], fill=lambda: fresh)
    assert meta["step"] == 120 and meta["extra"] == {"history_len": 2} and meta["lean"] == list(ck.LEAN_DROPPED)
    for field in ("params", "target_q", "opt_state", "norm", "hparams", "key", "iteration", "updates"):
        assert_same(getattr(state, field), getattr(world["ts2"], field))
    for field in ck.LEAN_DROPPED:
        assert_same(getattr(state, field), getattr(fresh, field))
    assert int(state.replay.count) == 0 < int(world["ts2"].replay.count)
    with pytest.raises(CheckpointError, match=r"checkpoint 120 of .* is a lean copy without replay, env_state, actor"):
        ck.restore(lean_dir, world["target"], world["cfg"])
    # a lean copy's lean copy (repacking a carried folder, carry.py) is the same copy, restoring the same state
    ck.save_lean_copy(lean_dir, tmp_path / "again")
    again, meta2 = ck.restore(tmp_path / "again", world["target"], world["cfg"], fill=lambda: fresh)
    assert meta2["step"] == 120 and meta2["lean"] == list(ck.LEAN_DROPPED) and meta2["checksum"] == meta["checksum"]
    assert_same(again, state)
    # the first chunk after it learns only once the replay has refilled (learning_starts); the next throughout
    s1, m1 = world["learner"].step(state)
    s2, m2 = world["learner"].step(s1)
    full = world["cfg"].chunk_iters * world["cfg"].updates_per_iter
    assert 0 < int(s1.updates) - int(world["ts2"].updates) < full and 0 < float(m1["learner/ready_frac"]) < 1
    assert int(s2.updates) - int(s1.updates) == full and float(m2["learner/ready_frac"]) == 1.0
    assert int(s2.iteration) == int(world["ts2"].iteration) + 2 * world["cfg"].chunk_iters
    # a kept array's bytes changed behind the file list: the (kept leaves') state checksum catches it
    _flip_behind_the_file_list(lean_dir)
    with pytest.raises(CheckpointError, match=r"checkpoint 120 .* is (corrupt \(checksum mismatch\)|unreadable \()"):
        ck.restore(lean_dir, world["target"], world["cfg"], fill=fresh)


def test_mjx_state_round_trip_is_bit_exact(tmp_path):
    """The MJX point mass's whole state (this file's other tests train the pure-JAX twin): its
    `mjx.Data`, of every dtype and some zero-size leaves, with the rest of a fresh TrainState, saves and
    restores bit for bit (learner.init only, no chunk compiled). After training, tests/test_api.py
    restores an MJX run's networks."""
    from mujoco import mjx

    cfg = Config(**{**TINY, "task": "pointmass-leftright"})
    state = make_train_step(cfg, envs.make(cfg.task), donate=False).init(jax.random.PRNGKey(3), hparams_from(cfg))
    assert isinstance(state.env_state.pipeline_state, mjx.Data)
    assert any(np.size(x) == 0 for x in jax.tree.leaves(state.env_state.pipeline_state))
    assert np.abs(np.asarray(state.env_state.pipeline_state.qpos)).max() > 0  # the reset's start noise
    ck.save(tmp_path, 1, state, cfg)
    restored, _ = ck.restore(tmp_path, jax.eval_shape(lambda: state), cfg)
    assert_same(restored, state)


def test_signature_and_meta_are_plain_json(world, run):
    sig = ck.signature(world["cfg"])
    assert json.loads(json.dumps(sig)) == sig
    assert {"task", "embedding", "latent_dim", "policy_hidden", "num_envs", "replay_capacity", "history"} <= set(sig)
    assert json.loads((ck.checkpoint_dir(run) / "120" / "meta.json").read_text()) == ck.read_meta(run, 120)


def test_keep_only_newest(world, tmp_path):
    for step in (10, 20, 30, 40):
        ck.save(tmp_path, step, world["ts1"], world["cfg"], keep=2)
    assert ck.list_checkpoints(tmp_path) == [30, 40]
    assert sorted(p.name for p in ck.checkpoint_dir(tmp_path).iterdir()) == ["30", "40"]
    ck.save(tmp_path, 40, world["ts2"], world["cfg"], keep=2)  # re-saving a step replaces it
    assert ck.list_checkpoints(tmp_path) == [30, 40]
    assert_same(ck.restore(tmp_path, world["target"], world["cfg"])[0], world["ts2"])


def test_relative_run_folder(world, tmp_path, monkeypatch):
    """A run folder given relative to the working directory (the default `runs/...`) saves and restores."""
    monkeypatch.chdir(tmp_path)
    ck.save("runs/rel", 10, world["ts1"], world["cfg"])
    assert_same(ck.restore("runs/rel", world["target"], world["cfg"])[0], world["ts1"])


def test_no_checkpoints(world, tmp_path):
    assert ck.list_checkpoints(tmp_path) == [] and ck.latest_valid(tmp_path) is None
    with pytest.raises(CheckpointError, match="no checkpoints in"):
        ck.restore(tmp_path, world["target"], world["cfg"])
    with pytest.raises(CheckpointError, match="checkpoint 7 at .* does not exist"):
        ck.read_meta(tmp_path, 7)


# ------------------------------------------------------------- interrupted saves


def _die_in_orbax_write(monkeypatch):
    real = ck._write_arrays

    def partial(path, arrays):  # write half of the arrays, then die
        real(path, dict(list(arrays.items())[: len(arrays) // 2]))
        raise OSError("No space left on device")

    monkeypatch.setattr(ck, "_write_arrays", partial)


def _die_before_rename(monkeypatch):
    def die(tmp, final):
        raise KeyboardInterrupt

    monkeypatch.setattr(ck, "_commit", die)


@pytest.mark.parametrize("die", [_die_in_orbax_write, _die_before_rename])
def test_interrupted_save_leaves_previous_checkpoint(world, run, monkeypatch, die):
    die(monkeypatch)
    with pytest.raises((OSError, KeyboardInterrupt)):
        ck.save(run, 140, world["ts2"], world["cfg"])
    monkeypatch.undo()
    assert ck.list_checkpoints(run) == [100, 120] and ck.latest_valid(run, world["cfg"]) == 120
    assert sorted(p.name for p in ck.checkpoint_dir(run).iterdir()) == ["100", "120"]
    assert_same(ck.restore(run, world["target"], world["cfg"])[0], world["ts2"])


def test_leftovers_of_a_killed_save_are_never_listed(world, run):
    ckdir = ck.checkpoint_dir(run)
    # What a kill leaves: our temporary folder (here complete but not renamed) and orbax's own.
    shutil.copytree(ckdir / "120", ckdir / ".tmp-140-deadbeef")
    shutil.copytree(ckdir / "120" / "arrays", ckdir / ".tmp-160-cafe" / "arrays.orbax-checkpoint-tmp")
    assert ck.list_checkpoints(run) == [100, 120] and ck.latest_valid(run) == 120
    ck.save(run, 130, world["ts1"], world["cfg"])  # the next save removes them
    assert sorted(p.name for p in ckdir.iterdir()) == ["100", "120", "130"]


KILLED_SAVER = textwrap.dedent("""
    import sys, numpy as np
    from skill_mjx import checkpoint as ck
    from skill_mjx.config import Config
    state = {"w": np.random.default_rng(0).normal(size=(64, 1024)).astype(np.float32), "n": np.arange(5000)}
    for step in range(1, 10_000):
        state["n"] = state["n"] + 1
        ck.save(sys.argv[1], step, state, Config(), keep=2)
        print(step, flush=True)
""")


def test_save_killed_at_a_random_moment(world, tmp_path):
    """SIGKILL a process that saves in a loop; every committed checkpoint is still intact."""
    proc = subprocess.Popen([sys.executable, "-c", KILLED_SAVER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "1"  # imports done, first save committed
        time.sleep(float(np.random.default_rng().uniform(0.05, 0.5)))
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    steps = ck.list_checkpoints(tmp_path)
    assert 1 <= len(steps) <= 3
    target = {"n": np.zeros(5000, np.int64), "w": np.zeros((64, 1024), np.float32)}
    for step in steps:
        state, _ = ck.restore(tmp_path, target, Config(), step=step)
        assert np.array_equal(state["n"], np.arange(5000) + step)


# -------------------------------------------------------------- incompatibility


@pytest.mark.parametrize("change, message", [
    ({"embedding": "bernoulli"}, "embedding='gaussian', config has 'bernoulli'"),
    ({"policy_hidden": (64, 64)}, "policy_hidden=[32, 32], config has [64, 64]"),
    ({"task": "pointmass-3goal"}, f"task='{fast_pointmass.NAME}', config has 'pointmass-3goal'"),
])
def test_signature_mismatch_names_key_and_both_values(world, run, change, message):
    other = Config(**{**TINY, **change})
    with pytest.raises(IncompatibleCheckpointError, match="checkpoint 120 .* was trained with " + re.escape(message)) as e:
        ck.restore(run, world["target"], other)
    assert "\n" not in str(e.value)
    with pytest.warns(CheckpointWarning) as warned:
        assert ck.latest_valid(run, other) is None
    assert [str(w.message) for w in warned] == [
        f"checkpoint {step} was trained with {message}; no valid checkpoint left" for step in (120, 100)]
    assert ck.latest_valid(run) == 120  # without a config only integrity counts


def test_structure_mismatch_names_the_leaf(world, run):
    bad = world["target"].replace(key=jax.ShapeDtypeStruct((3,), np.uint32))
    with pytest.raises(IncompatibleCheckpointError, match=r"leaf \.key is uint32\[2\] in the checkpoint, uint32\[3\]"):
        ck.restore(run, bad, world["cfg"], step=120)
    with pytest.raises(IncompatibleCheckpointError, match=r"structure \(checkpoint has extra \.params"):
        ck.restore(run, world["target"].replace(params=None), world["cfg"], step=120)


# ------------------------------------------------------------------ corruption


def _truncate(run):
    f = array_file(run)
    os.truncate(f, f.stat().st_size // 2)


def _flip(run):
    f = array_file(run)
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))


def _flip_behind_the_file_list(run):
    """`_flip`, then the file list of checkpoint 120 rewritten to match the damaged files."""
    _flip(run)
    meta_path = ck.checkpoint_dir(run) / "120" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["files"] = {rel: {"size": f.stat().st_size, "sha256": ck.file_sha256(f)}
                     for rel in meta["files"] for f in [ck.checkpoint_dir(run) / "120" / rel]}
    meta_path.write_text(json.dumps(meta))


def _edit_meta(run, **changes):
    path = ck.checkpoint_dir(run) / "120" / "meta.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


CORRUPTIONS = {
    "truncated array file": (_truncate, r"is corrupt \(array file arrays/.* is \d+ bytes, \d+ were written\)"),
    "flipped bytes": (_flip, r"is corrupt \(array file arrays/.* fails its checksum\)"),
    "deleted array file": (lambda run: array_file(run).unlink(), r"is corrupt \(array file arrays/.* is missing\)"),
    "deleted metadata": (lambda run: (ck.checkpoint_dir(run) / "120" / "meta.json").unlink(),
                         r"is missing its metadata file meta\.json"),
    "garbled metadata": (lambda run: (ck.checkpoint_dir(run) / "120" / "meta.json").write_text('{"format_vers'),
                         r"has unreadable metadata \(meta\.json: .*\)"),
    "metadata fields": (lambda run: _edit_meta(run, leaves="oops"), r"has malformed metadata \(meta\.json lacks a valid leaves\)"),
    "wrong format version": (lambda run: _edit_meta(run, format_version=99), f"has format version 99; this code reads version {ck.FORMAT_VERSION}"),
    "leaf checksum": (lambda run: _edit_meta(run, checksum="sha256:" + "0" * 64), r"is corrupt \(checksum mismatch\)"),
}


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_corruption_is_named_and_latest_valid_falls_back(world, run, name):
    damage, problem = CORRUPTIONS[name]
    damage(run)
    with pytest.raises(CheckpointError, match=f"checkpoint 120 at {ck.checkpoint_dir(run) / '120'} {problem}") as e:
        ck.restore(run, world["target"], world["cfg"], step=120)
    assert type(e.value) is CheckpointError and "\n" not in str(e.value)
    assert ck.list_checkpoints(run) == [100, 120]
    with pytest.warns(CheckpointWarning, match=f"checkpoint 120 {problem}; falling back to 100"):
        assert ck.latest_valid(run, world["cfg"]) == 100
    with pytest.warns(CheckpointWarning, match="falling back to 100"):
        state, meta = ck.restore(run, world["target"], world["cfg"])
    assert meta["step"] == 100
    assert_same(state, world["ts1"])


def test_array_data_changed_behind_the_file_checksums(world, run):
    """Flipped bytes with a matching file list (e.g. damaged before the files were hashed): the state checksum."""
    _flip_behind_the_file_list(run)
    with pytest.raises(CheckpointError, match=r"checkpoint 120 .* is (corrupt \(checksum mismatch\)|unreadable \()"):
        ck.restore(run, world["target"], world["cfg"], step=120)


def test_all_checkpoints_bad(world, run):
    for step in (100, 120):
        (ck.checkpoint_dir(run) / str(step) / "meta.json").unlink()
    with pytest.warns(CheckpointWarning) as warned:
        assert ck.latest_valid(run) is None
    assert [str(w.message) for w in warned] == [
        f"checkpoint {step} is missing its metadata file meta.json; no valid checkpoint left" for step in (120, 100)]
    with pytest.raises(CheckpointError, match=r"checkpoint 120 .* missing its metadata .* \(and 1 older checkpoint"):
        ck.restore(run, world["target"], world["cfg"])


def test_at_common_step_tries_the_newest_step_all_folders_hold_then_older_ones(tmp_path):
    """checkpoint.at_common_step (a sweep's resume, carry.py's lean copies): the newest step every folder
    holds first (a step only some hold is skipped), an older one when the attempt raises CheckpointError,
    an IncompatibleCheckpointError at once, and an error naming the common steps and each step's problem."""
    a, b = tmp_path / "a", tmp_path / "b"
    for d, steps in ((a, (10, 20)), (b, (10, 20, 30))):
        for s in steps:
            (d / "checkpoints" / str(s)).mkdir(parents=True)
    tried = []

    def attempt(step, bad=(20,), error=CheckpointError):
        tried.append(step)
        if step in bad:
            raise error(f"bad {step}")
        return f"ok {step}"

    assert ck.at_common_step([a, b], attempt, "x") == "ok 10" and tried == [20, 10]
    with pytest.raises(CheckpointError, match=r"^none \(common steps: \[10, 20\]\); 20: bad 20; 10: bad 10$"):
        ck.at_common_step([a, b], lambda s: attempt(s, bad=(10, 20)), "none")
    tried.clear()
    with pytest.raises(IncompatibleCheckpointError, match="bad 20"):
        ck.at_common_step([a, b], lambda s: attempt(s, error=IncompatibleCheckpointError), "x")
    assert tried == [20]
    with pytest.raises(CheckpointError, match=r"^y \(common steps: none\)$"):
        ck.at_common_step([a, tmp_path / "empty"], attempt, "y")

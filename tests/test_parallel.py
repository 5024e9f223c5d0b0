"""Data parallel over devices and processes (skill_mjx.parallel, skill_mjx.distributed): 4 shards on
1 device == 4 shards on 4 devices == 4 shards on 2 processes of 2 devices.

The one-device reference and the 4-device run are in one subprocess with
XLA_FLAGS=--xla_force_host_platform_device_count=4 (the flag must be set before JAX starts): shards
on one device by vmap, on four by shard_map over a ("shard",) mesh. It saves the reference, which
the two-process run (two `python -m skill_mjx pretrain` processes, SKILL_MJX_COORDINATOR /
NUM_PROCESSES / PROCESS_ID on 127.0.0.1, each with 2 forced host devices: 4 global devices, CPU
collectives over gloo) is compared with too: process 0's checkpoint (every shard, gathered from
both processes) must equal it to float tolerance, and process 0 alone writes.

They train the point mass's pure-JAX twin (tests/fast_pointmass.py; the processes import it through
SKILL_MJX_TASK_MODULES): the subject is the trainer's sharding, and the twin's state holds a
zero-size leaf as MJX's does, which the one-compile check below needs.
"""

import json
import os
import socket
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import fast_pointmass
from skill_mjx import checkpoint, envs
from skill_mjx.config import Config, ConfigError, from_dict, parse_overrides
from skill_mjx.learner import hparams_from
from skill_mjx.parallel import make_sharded_train_step, shard_config
from skill_mjx.train import read_run_config

TINY = [f"task={fast_pointmass.NAME}", "num_envs=8", "batch_size=8", "seq_len=4", "history=2", "chunk_iters=12",
        "learning_starts=16", "replay_capacity=800", "policy_hidden=[16,16]", "q_hidden=[16,16]",
        "inference_hidden=[16,16]", "episode_length=10"]
RUN = ["devices=0", "total_env_steps=192", "eval_every=0", "eval_episodes=1", "eval_samples=1"]  # 2 chunks

SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    from skill_mjx import envs  # the twin's task resolves through SKILL_MJX_TASK_MODULES (fast_pointmass.ENV)
    from skill_mjx.config import Config, from_dict, parse_overrides
    from skill_mjx.learner import hparams_from
    from skill_mjx.parallel import make_sharded_train_step
    cfg = from_dict(parse_overrides(json.loads(sys.argv[2])), Config())
    env = envs.make(cfg.task)
    # 4 shards on one device (vmap): the reference, saved for the two-process test ...
    sl = make_sharded_train_step(cfg, env, shards=4, devices=jax.devices()[:1], donate=False)
    s1 = sl.init(jax.random.PRNGKey(cfg.seed), hparams_from(cfg))
    ms1 = []
    for _ in range(2):
        s1, m1 = sl.step(s1)
        ms1.append({"loss/critic": float(m1["loss/critic"]), "episodes": np.asarray(m1["episodes"]).tolist()})
    np.savez(sys.argv[1] + "/reference.npz", *jax.device_get(jax.tree.leaves(s1)))
    json.dump(ms1, open(sys.argv[1] + "/reference.json", "w"))
    # ... and on 4 devices (shard_map), through train() (devices=0: all of them), then restore_run;
    # JAX's compile log counts the programs it compiles (the chunk is jit(step))
    import logging
    from jax.sharding import PartitionSpec
    from skill_mjx.parallel import unshard
    from skill_mjx.train import restore_run, train
    compiled = []
    class Log(logging.Handler):
        def emit(self, record):
            compiled.append(record.getMessage().split(" with ")[0])
    logging.getLogger("jax._src.interpreters.pxla").addHandler(Log())
    jax.config.update("jax_log_compiles", True)
    res = train(from_dict(parse_overrides(json.loads(sys.argv[3])), cfg).replace(run_dir=sys.argv[1], run_name="dp"),
                verbose=False)
    jax.config.update("jax_log_compiles", False)
    s4, m4 = res.state, res.history[-1]
    leaves = lambda s: [np.asarray(x) for x in jax.tree.leaves((s.params, s.target_q, s.opt_state, s.norm))]
    l1, l4 = leaves(s1), leaves(s4)
    _, restored, rcfg, _, rstep = restore_run(res.run_dir)
    same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(unshard(s4.params)),
                                                    jax.tree.leaves(restored.params)))
    # its skills export (one device's copy of the replicated networks) reads back the same networks
    from skill_mjx.export import export_skills, restore_params
    export_skills(res.run_dir, sys.argv[1] + "/dp-skills")
    _, eparams, enorm, ecfg, _ = restore_params(sys.argv[1] + "/dp-skills")
    export_same = ecfg.devices == 1 and all(
        np.array_equal(a, b) for a, b in zip(jax.tree.leaves((restored.params, restored.norm)),
                                             jax.tree.leaves((eparams, enorm))))
    info = json.load(open(sys.argv[1] + "/dp-skills/skills.json"))
    print(json.dumps({
        "train_devices": rcfg.devices, "restored_same": same, "restored_step": rstep, "export_same": export_same,
        "export_devices": info["devices"], "chunks": len(res.history),
        "chunk_compiles": compiled.count("Compiling jit(step)"),
        "unsharded_leaves": sum(x.sharding.spec != PartitionSpec("shard") for x in jax.tree.leaves(s4)),
        "zero_size_leaves": sum(x.size == 0 for x in jax.tree.leaves(s4)),
        "train_updates": m4["updates"], "evals": len(res.evals),
        "devices": len(jax.devices()),
        "placed_on": len(s4.params.q["params"]["MLP_0"]["Dense_0"]["kernel"].sharding.device_set),
        "updates": np.asarray(s4.updates).tolist(),
        # relative to each leaf's scale (Adam's second moments reach ~1e3 here)
        "max_diff": max(float(np.abs(a - b).max()) / max(1.0, float(np.abs(a).max())) for a, b in zip(l1, l4)),
        "max_shard_spread": max(float(np.abs(x - x[:1]).max()) for x in l4),
        "env_obs_differ": bool(np.abs(np.asarray(s4.env_state.obs)[0] - np.asarray(s4.env_state.obs)[1]).max() > 0),
        "episodes": float(np.sum(m4["episodes"])), "episodes_1dev": float(np.sum(m1["episodes"])),
        "critic": float(m4["loss/critic"]), "critic_1dev": float(m1["loss/critic"]),
    }))
""")


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    """SCRIPT's figures, and the folder that holds its one-device reference (reference.npz/json)."""
    out = tmp_path_factory.mktemp("one-process")
    env = dict(os.environ, **fast_pointmass.ENV, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(out), json.dumps(TINY), json.dumps(RUN)], capture_output=True,
                         text=True, env=env, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1]), out


def test_four_devices_match_one_device_with_the_same_total_batch(one_process):
    r, _ = one_process
    assert r["devices"] == 4 and r["placed_on"] == 4  # the 4-device run really is spread over 4 devices
    assert min(r["updates"]) > 0 and len(set(r["updates"])) == 1  # it learned, every shard the same count
    assert r["max_shard_spread"] == 0.0  # params, targets, optimizer, obs statistics identical on all shards
    assert r["max_diff"] < 1e-5, r  # 1 device (vmap) vs 4 devices (shard_map): float tolerance
    assert r["env_obs_differ"]  # shards run their own envs
    # the 2nd chunk (steps 13-24 of 10-step episodes) ends one episode in each of the 8 envs: counts
    # are summed over the shards
    assert r["episodes"] == r["episodes_1dev"] == 8
    assert abs(r["critic"] - r["critic_1dev"]) < 1e-5
    # train(devices=0) used all 4, wrote the resolved count, and its checkpoint restores on one device
    assert r["train_devices"] == 4 and r["chunks"] == 2 and r["train_updates"] > 0 and r["evals"] == 1
    # one compile of the chunk for both chunks: every state leaf comes back sharded over the shard
    # axis as it went in (left to XLA, the zero-size ones came back replicated: a second compile)
    assert r["chunk_compiles"] == 1 and r["unsharded_leaves"] == 0 and r["zero_size_leaves"] > 0, r
    assert r["restored_same"] and r["restored_step"] == 192  # the newest checkpoint, by its step
    # ... and exports to skills that record the 4 devices and restore the same networks on one
    assert r["export_same"] and r["export_devices"] == 4


def test_shard_config_divides_and_names_what_does_not():
    cfg = Config(task="pointmass-4goal", num_envs=16, batch_size=32, replay_capacity=4000, learning_starts=1000)
    s = shard_config(cfg, 4)
    assert (s.num_envs, s.batch_size, s.replay_capacity, s.learning_starts) == (4, 8, 1000, 250)
    with pytest.raises(ConfigError, match="batch_size=32 is not divisible by the 3 shards"):
        shard_config(cfg.replace(num_envs=12), 3)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_match_one_process(tmp_path, one_process):
    _, ref = one_process
    runs, port = tmp_path / "runs", _free_port()
    env = dict(os.environ, **fast_pointmass.ENV, JAX_PLATFORMS="cpu", SKILL_MJX_COORDINATOR=f"127.0.0.1:{port}",
               SKILL_MJX_NUM_PROCESSES="2",
               XLA_FLAGS="--xla_force_host_platform_device_count=2")
    tiny = tmp_path / "tiny.yaml"  # the whole config (not experiments/pointmass-leftright.yaml)
    tiny.write_text("".join(line.replace("=", ": ", 1) + "\n" for line in TINY))
    cmd = [sys.executable, "-m", "skill_mjx", "pretrain", "--config", str(tiny), *RUN, f"run_dir={runs}", "run_name=mh"]
    logs = [(open(tmp_path / f"out{i}", "w"), open(tmp_path / f"err{i}", "w")) for i in range(2)]
    procs = [subprocess.Popen(cmd, env=dict(env, SKILL_MJX_PROCESS_ID=str(i)), stdout=out, stderr=err)
             for i, (out, err) in enumerate(logs)]
    try:
        codes = [p.wait(timeout=600) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for f in (f for pair in logs for f in pair):
            f.close()
    out = [(tmp_path / f"out{i}").read_text() for i in range(2)]
    assert codes == [0, 0], [(tmp_path / f"err{i}").read_text()[-3000:] for i in range(2)]
    # process 0 alone wrote: one run folder, one "run folder" line
    assert [p.name for p in runs.iterdir()] == ["mh"]
    assert f"run folder: {runs / 'mh'}" in out[0] and "run folder" not in out[1]
    run = runs / "mh"
    cfg = from_dict(parse_overrides(TINY))
    rcfg = read_run_config(run)
    assert rcfg == from_dict(parse_overrides(RUN), cfg).replace(devices=4, run_dir=str(runs), run_name="mh")
    assert rcfg.devices == 4  # devices=0: all 4 devices of both processes
    # the checkpoint holds every shard (replays, envs, networks) of both processes, as one process has them
    sl = make_sharded_train_step(cfg, envs.make(cfg.task), shards=4, devices=jax.devices()[:1], donate=False)
    target = jax.eval_shape(sl.init, jax.random.PRNGKey(cfg.seed), hparams_from(cfg))
    restored, meta = checkpoint.restore(run, target, rcfg)
    assert meta["step"] == 192 and meta["extra"] == {"chunk": 2, "evals": 1}
    with np.load(ref / "reference.npz") as z:
        state = jax.tree.unflatten(jax.tree.structure(target), [z[f"arr_{i}"] for i in range(len(z.files))])
    # float tolerance, relative to 1 + |value| (Adam's second moments are ~1e3): the all-reduce over
    # processes sums in another order
    diffs = [float((np.abs(a - b) / (1 + np.abs(b))).max()) if np.size(a) else 0.0
             for a, b in zip(map(np.float64, jax.tree.leaves(restored)), map(np.float64, jax.tree.leaves(state)))]
    assert max(diffs) < 1e-5, max(diffs)
    assert np.asarray(state.updates).min() > 0
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(records) == 2 and len((run / "eval.jsonl").read_text().splitlines()) == 1
    assert records[-1]["updates"] == int(np.asarray(state.updates)[0])
    for r, m in zip(records, json.loads((ref / "reference.json").read_text())):
        assert abs(r["loss/critic"] - m["loss/critic"]) < 1e-5
        assert r["episodes"] == m["episodes"]

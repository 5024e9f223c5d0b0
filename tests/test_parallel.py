"""Data parallel over devices (skill_mjx.parallel): 4 shards on 1 device == 4 shards on 4 devices.

The comparison runs in a subprocess with XLA_FLAGS=--xla_force_host_platform_device_count=4 (the
flag must be set before JAX starts): both runs there, shards on one device by vmap, on four by
shard_map over a ("shard",) mesh.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from skill_mjx.config import Config, ConfigError
from skill_mjx.parallel import shard_config

SCRIPT = textwrap.dedent("""
    import json
    import jax, numpy as np
    from skill_mjx import envs
    from skill_mjx.config import Config, from_dict, parse_overrides
    from skill_mjx.learner import hparams_from
    from skill_mjx.parallel import make_sharded_train_step
    tiny = ["num_envs=8", "batch_size=8", "seq_len=4", "history=2", "chunk_iters=12", "learning_starts=16",
            "replay_capacity=800", "policy_hidden=[16,16]", "q_hidden=[16,16]", "inference_hidden=[16,16]",
            "episode_length=10"]
    cfg = from_dict(parse_overrides(tiny), Config(task="pointmass-leftright"))
    env = envs.make(cfg.task)
    # 4 shards on one device (vmap) ...
    sl = make_sharded_train_step(cfg, env, shards=4, devices=jax.devices()[:1], donate=False)
    s1 = sl.init(jax.random.PRNGKey(0), hparams_from(cfg))
    for _ in range(2):
        s1, m1 = sl.step(s1)
    # ... and on 4 devices (shard_map), through train() (devices=0: all of them), then restore_run;
    # JAX's compile log counts the programs it compiles (the chunk is jit(step))
    import logging, sys
    from jax.sharding import PartitionSpec
    from skill_mjx.parallel import unshard
    from skill_mjx.train import restore_run, train
    compiled = []
    class Log(logging.Handler):
        def emit(self, record):
            compiled.append(record.getMessage().split(" with ")[0])
    logging.getLogger("jax._src.interpreters.pxla").addHandler(Log())
    jax.config.update("jax_log_compiles", True)
    res = train(cfg.replace(devices=0, total_env_steps=192, eval_every=0, eval_episodes=1, eval_samples=1,
                            run_dir=sys.argv[1], run_name="dp"), verbose=False)
    jax.config.update("jax_log_compiles", False)
    s4, m4 = res.state, res.history[-1]
    leaves = lambda s: [np.asarray(x) for x in jax.tree.leaves((s.params, s.target_q, s.opt_state, s.norm))]
    l1, l4 = leaves(s1), leaves(s4)
    _, restored, rcfg, _ = restore_run(res.run_dir)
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
        "train_devices": rcfg.devices, "restored_same": same, "export_same": export_same,
        "export_devices": info["devices"], "chunks": len(res.history),
        "chunk_compiles": compiled.count("Compiling jit(step)"),
        "unsharded_leaves": sum(x.sharding.spec != PartitionSpec("shard") for x in jax.tree.leaves(s4)),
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


def test_four_devices_match_one_device_with_the_same_total_batch(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], capture_output=True, text=True, env=env,
                         timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    r = json.loads(res.stdout.strip().splitlines()[-1])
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
    assert r["chunk_compiles"] == 1 and r["unsharded_leaves"] == 0, r
    assert r["restored_same"]
    # ... and exports to skills that record the 4 devices and restore the same networks on one
    assert r["export_same"] and r["export_devices"] == 4


def test_shard_config_divides_and_names_what_does_not():
    cfg = Config(task="pointmass-4goal", num_envs=16, batch_size=32, replay_capacity=4000, learning_starts=1000)
    s = shard_config(cfg, 4)
    assert (s.num_envs, s.batch_size, s.replay_capacity, s.learning_starts) == (4, 8, 1000, 250)
    with pytest.raises(ConfigError, match="batch_size=32 is not divisible by the 3 shards"):
        shard_config(cfg.replace(num_envs=12), 3)

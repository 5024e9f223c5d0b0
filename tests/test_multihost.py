"""A run over two processes (`jax.distributed`, skill_mjx.distributed) == the same shards in one process.

Two `python -m skill_mjx pretrain` processes (SKILL_MJX_COORDINATOR / NUM_PROCESSES / PROCESS_ID on
127.0.0.1, each with 2 forced host devices: 4 global devices, CPU collectives over gloo) train 4
shards for 2 chunks; meanwhile this process runs the same 4 shards on its one device (vmap, as in
tests/test_parallel.py). Process 0's checkpoint (every shard, gathered from both processes) must
equal that state to float tolerance, and process 0 alone writes.
"""

import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from skill_mjx import checkpoint, distributed, envs
from skill_mjx.cli import start_processes
from skill_mjx.config import ConfigError, from_dict, load, parse_overrides
from skill_mjx.learner import hparams_from
from skill_mjx.parallel import make_sharded_train_step
from skill_mjx.train import build_learner, read_run_config

TINY = ["task=pointmass-leftright", "num_envs=8", "batch_size=8", "seq_len=2", "history=1", "chunk_iters=12",
        "learning_starts=16", "replay_capacity=800", "policy_hidden=[8]", "q_hidden=[8]", "inference_hidden=[8]",
        "episode_length=10"]
RUN = ["devices=0", "total_env_steps=192", "eval_every=0", "eval_episodes=1", "eval_samples=1"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_match_one_process(tmp_path):
    runs, port = tmp_path / "runs", _free_port()
    # LLVM -O0: the workers compile their chunk ~40% faster (the comparison is to float tolerance anyway)
    env = dict(os.environ, JAX_PLATFORMS="cpu", SKILL_MJX_COORDINATOR=f"127.0.0.1:{port}", SKILL_MJX_NUM_PROCESSES="2",
               XLA_FLAGS="--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0")
    tiny = tmp_path / "tiny.yaml"  # the whole config (not experiments/pointmass-leftright.yaml)
    tiny.write_text("".join(line.replace("=", ": ", 1) + "\n" for line in TINY))
    cmd = [sys.executable, "-m", "skill_mjx", "pretrain", "--config", str(tiny), *RUN, f"run_dir={runs}", "run_name=mh"]
    logs = [(open(tmp_path / f"out{i}", "w"), open(tmp_path / f"err{i}", "w")) for i in range(2)]
    procs = [subprocess.Popen(cmd, env=dict(env, SKILL_MJX_PROCESS_ID=str(i)), stdout=out, stderr=err)
             for i, (out, err) in enumerate(logs)]
    try:
        # meanwhile, the same 4 shards on this process's one device
        cfg = load(tiny)
        sl = make_sharded_train_step(cfg, envs.make(cfg.task), shards=4, devices=jax.devices()[:1], donate=False)
        state = sl.init(jax.random.PRNGKey(cfg.seed), hparams_from(cfg))
        metrics = []
        for _ in range(2):
            state, m = sl.step(state)
            metrics.append(jax.device_get(m))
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
    rcfg = read_run_config(run)
    assert rcfg == from_dict(parse_overrides(RUN), cfg).replace(devices=4, run_dir=str(runs), run_name="mh")
    assert rcfg.devices == 4  # devices=0: all 4 devices of both processes
    # the checkpoint holds every shard (replays, envs, networks) of both processes, as one process has them
    restored, meta = checkpoint.restore(run, jax.eval_shape(lambda: state), rcfg)
    assert meta["step"] == 192 and meta["extra"] == {"chunk": 2, "evals": 1}
    # float tolerance, relative to 1 + |value| (Adam's second moments are ~1e3): the all-reduce over
    # processes sums in another order
    diffs = [float((np.abs(a - b) / (1 + np.abs(b))).max()) if np.size(a) else 0.0
             for a, b in zip(map(np.float64, jax.tree.leaves(restored)), map(np.float64, jax.tree.leaves(state)))]
    assert max(diffs) < 1e-5, max(diffs)
    assert np.asarray(state.updates).min() > 0
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(records) == 2 and len((run / "eval.jsonl").read_text().splitlines()) == 1
    assert records[-1]["updates"] == int(np.asarray(state.updates)[0])
    for r, m in zip(records, metrics):
        assert abs(r["loss/critic"] - float(m["loss/critic"])) < 1e-5
        assert r["episodes"] == np.asarray(m["episodes"]).tolist()


def test_environment_asks_for_several_processes_only_when_told():
    assert distributed.requested({}) is None
    assert distributed.requested({"SLURM_JOB_ID": "7", "SKILL_MJX_DISTRIBUTED": "0"}) is None
    assert distributed.requested({"SKILL_MJX_DISTRIBUTED": "1"}) == {
        "coordinator_address": None, "num_processes": None, "process_id": None}
    assert distributed.requested({"SKILL_MJX_COORDINATOR": "10.0.0.1:1234", "SKILL_MJX_NUM_PROCESSES": "4",
                                  "SKILL_MJX_PROCESS_ID": "3"}) == {
        "coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 3}
    bad = [({"SKILL_MJX_PROCESS_ID": "one"}, "SKILL_MJX_PROCESS_ID='one' is not an integer"),
           ({"SKILL_MJX_NUM_PROCESSES": "0"}, "SKILL_MJX_NUM_PROCESSES=0 must be >= 1"),
           ({"SKILL_MJX_NUM_PROCESSES": "2", "SKILL_MJX_PROCESS_ID": "2"}, "SKILL_MJX_PROCESS_ID=2 must be < "),
           ({"SKILL_MJX_COORDINATOR": "10.0.0.1"}, "SKILL_MJX_COORDINATOR='10.0.0.1' is not host:port"),
           ({"SKILL_MJX_DISTRIBUTED": "yes"}, "SKILL_MJX_DISTRIBUTED='yes' must be 1"),
           ({"SKILL_MJX_DISTRIBUTED": "0", "SKILL_MJX_PROCESS_ID": "1"}, "contradicts SKILL_MJX_PROCESS_ID")]
    for environ, message in bad:
        with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
            distributed.requested(environ)


def test_cli_refuses_bad_values_and_other_commands(monkeypatch, capsys):
    monkeypatch.setenv("SKILL_MJX_PROCESS_ID", "x")
    assert start_processes(["pretrain", "--task", "pointmass"]) == 2
    assert "error: SKILL_MJX_PROCESS_ID='x' is not an integer" in capsys.readouterr().err
    monkeypatch.setenv("SKILL_MJX_PROCESS_ID", "1")
    assert start_processes(["sweep", "--exp", "x.yaml"]) == 2
    assert "only pretrain runs over several processes" in capsys.readouterr().err
    monkeypatch.delenv("SKILL_MJX_PROCESS_ID")
    assert start_processes(["pretrain"]) is None  # nothing set: nothing happens


def test_a_run_over_several_processes_uses_all_their_devices(monkeypatch):
    one = jax.local_devices()[0]
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    monkeypatch.setattr(jax, "devices", lambda: [one] * 4)  # as 2 processes of 2 devices see them
    cfg = from_dict(parse_overrides(TINY))
    for devices in (1, 2):
        with pytest.raises(ConfigError, match=rf"devices={devices} in a run of 2 processes; use devices: 0 "
                                              r"\(DEVICES=all: the 4 devices of all processes\)"):
            build_learner(cfg.replace(devices=devices), envs.make(cfg.task))

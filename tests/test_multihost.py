"""Runs over several processes (`jax.distributed`, skill_mjx.distributed): when the environment asks
for them, bad values and commands refused, and all processes' devices used. The run over two real
processes, against the same shards in one process, is tests/test_parallel.py's
test_two_processes_match_one_process (it shares that file's one-device reference).
"""

import jax
import pytest

from skill_mjx import distributed, envs
from skill_mjx.cli import start_processes
from skill_mjx.config import Config, ConfigError
from skill_mjx.train import build_learner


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
    cfg = Config(task="pointmass-leftright")  # refused before any shape matters
    for devices in (1, 2):
        with pytest.raises(ConfigError, match=rf"devices={devices} in a run of 2 processes; use devices: 0 "
                                              r"\(DEVICES=all: the 4 devices of all processes\)"):
            build_learner(cfg.replace(devices=devices), envs.make(cfg.task))

"""Helpers shared by the test files and tests/soak.py (which runs as a script: tests/ is then on sys.path)."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The tiny point-mass sizes of the pipeline, api, explore and fault tests and of the soak: one set,
# so the compiled chunks are shared through the persistent compile cache. One chunk = 25 iterations
# x 4 envs = CHUNK env steps.
TINY = ["num_envs=4", "batch_size=8", "seq_len=4", "history=2", "chunk_iters=25", "learning_starts=40",
        "replay_capacity=2000", "policy_hidden=[32,32]", "q_hidden=[32,32]", "inference_hidden=[32,32]",
        "eval_episodes=1", "eval_samples=2", "eval_every=200"]
CHUNK = 100


def tiny_config(**kw):
    """The Config of TINY (and `kw`) on the left-right point mass, without the task's experiment file."""
    from skill_mjx.config import Config, from_dict, parse_overrides

    return from_dict({**parse_overrides(TINY), **kw}, Config(task="pointmass-leftright"))


# The test session's environment (tests/conftest.py sets it under pytest, where a variable is not
# already set): one persistent compile cache (CI on 2 cores compiles slowly) that keeps every
# program, the small ones of eager calls too (the other worker and the CLI runs read them back), and
# one XLA thread.
SESSION_ENV = {
    "JAX_COMPILATION_CACHE_DIR": str(ROOT / ".jax_cache"),
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
}


def subprocess_env() -> dict:
    """The environment of a `python -m skill_mjx` child: CPU and SESSION_ENV (what is already set,
    as under pytest, is kept; the soak, run alone, gets SESSION_ENV here), so restarts reuse programs."""
    return {**SESSION_ENV, **os.environ, "JAX_PLATFORMS": "cpu"}


def run_module(*args: str, cwd=None, env: dict | None = None) -> subprocess.CompletedProcess:
    """`python -m skill_mjx ARGS` in a new process, output captured (the CLI as a user runs it);
    `env`: variables to add (e.g. SKILL_MJX_TASK_MODULES)."""
    return subprocess.run([sys.executable, "-m", "skill_mjx", *args], capture_output=True, text=True,
                          cwd=cwd or ROOT, env={**subprocess_env(), **(env or {})})


def in_process_cli(*argv: str) -> tuple[int, str, str]:
    """`cli.main(argv)` with stdout/stderr captured; an exception escaping main fails the test."""
    from skill_mjx import cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(list(argv))
    return rc, out.getvalue(), err.getvalue()


def cli_here(*argv: str) -> subprocess.CompletedProcess:
    """`in_process_cli` as a CompletedProcess: the CLI without a new process (no imports paid per
    call), for commands that stop on bad input; `python -m skill_mjx` itself is run by the tests
    that train through it and by one bad-input case."""
    rc, out, err = in_process_cli(*argv)
    return subprocess.CompletedProcess(list(argv), rc, out, err)

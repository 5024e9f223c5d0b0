"""Runs over several processes (hosts) through `jax.distributed`.

`python -m skill_mjx pretrain` calls `jax.distributed.initialize` before any
other JAX use when the environment asks for it:

    SKILL_MJX_DISTRIBUTED=1            initialize; JAX detects the rest (SLURM, Open MPI, ...)
    SKILL_MJX_COORDINATOR=host:port    process 0's address (any free port, the same on every process)
    SKILL_MJX_NUM_PROCESSES=N          the number of processes
    SKILL_MJX_PROCESS_ID=i             this process, 0 <= i < N

Setting any of the last three also asks for it (the ones left out are
detected as above). With none set nothing happens: one process, as before.
Cluster variables alone (SLURM's) do not start a multi-process run: a
one-process job under SLURM stays one process.

The training loop (`skill_mjx.train`) then runs one program over the global
devices: every process steps the same compiled chunks on its own devices'
shards, and process 0 alone writes files (`is_writer`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import jax
import numpy as np
from jax.experimental import multihost_utils

from skill_mjx.config import ConfigError

SWITCH = "SKILL_MJX_DISTRIBUTED"
COORDINATOR, NUM_PROCESSES, PROCESS_ID = "SKILL_MJX_COORDINATOR", "SKILL_MJX_NUM_PROCESSES", "SKILL_MJX_PROCESS_ID"


def _int(environ: Mapping[str, str], name: str, low: int) -> int | None:
    text = environ.get(name, "").strip()
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"{name}={text!r} is not an integer") from None
    if value < low:
        raise ConfigError(f"{name}={value} must be >= {low}")
    return value


def requested(environ: Mapping[str, str] = os.environ) -> dict | None:
    """`jax.distributed.initialize`'s arguments if `environ` asks for a multi-process run, else None."""
    switch = environ.get(SWITCH, "").strip()
    if switch not in ("", "0", "1"):
        raise ConfigError(f"{SWITCH}={switch!r} must be 1 (a multi-process run) or 0")
    address = environ.get(COORDINATOR, "").strip() or None
    num, pid = _int(environ, NUM_PROCESSES, 1), _int(environ, PROCESS_ID, 0)
    explicit = [name for name, v in ((COORDINATOR, address), (NUM_PROCESSES, num), (PROCESS_ID, pid)) if v is not None]
    if switch == "0" and explicit:
        raise ConfigError(f"{SWITCH}=0 contradicts {', '.join(explicit)}; unset one or the other")
    if switch != "1" and not explicit:
        return None
    if address is not None:
        host, _, port = address.rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"{COORDINATOR}={address!r} is not host:port")
    if num is not None and pid is not None and pid >= num:
        raise ConfigError(f"{PROCESS_ID}={pid} must be < {NUM_PROCESSES}={num}")
    return {"coordinator_address": address, "num_processes": num, "process_id": pid}


def initialize(environ: Mapping[str, str] = os.environ) -> bool:
    """`jax.distributed.initialize(...)` if `environ` asks for it (see the module doc); whether it did.

    Must run before anything initializes a JAX backend (importing `skill_mjx.train` does).
    """
    args = requested(environ)
    if args is None:
        return False
    try:
        jax.distributed.initialize(**args)
    except (ValueError, TypeError) as e:  # e.g. "Number of processes must be defined." (nothing to detect it from)
        given = ", ".join(f"{k}={v}" for k, v in args.items() if v is not None) or "nothing given"
        raise ConfigError(f"jax.distributed.initialize failed ({given}): {e}") from e
    return True


def is_writer() -> bool:
    """Whether this process writes the run folder (process 0; the only one in a one-process run)."""
    return jax.process_index() == 0


def any_process(flag: bool) -> bool:
    """Whether `flag` is set on any process: a collective (every process must call it, in the same
    order); in a one-process run `flag` itself, without touching a device."""
    if jax.process_count() == 1:
        return bool(flag)
    return bool(np.max(multihost_utils.process_allgather(np.int32(bool(flag)))))


def lead_does(action, errors, stand_in: Exception):
    """`action()` on process 0 alone; if it raises one of `errors` there, every process raises:
    process 0 its error, the others `stand_in`. A collective (every process must call it, in the
    same order); in a one-process run simply `action()`. Returns its result (None off process 0)."""
    result, error = None, None
    if is_writer():
        try:
            result = action()
        except errors as e:
            error = e
    if any_process(error is not None):
        raise error or stand_in
    return result

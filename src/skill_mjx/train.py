"""The host-side training loop: build, run compiled chunks, evaluate, log, checkpoint.

Only logging, evaluation, files and signals are handled here; all training
work is inside `Learner.step` (one compiled chunk of ``chunk_iters``
iterations). A run resumed from its newest valid checkpoint continues with
bit-identical numbers on CPU (tests/test_pipeline.py): the metrics files are
cut back to the checkpoint's chunk, and evaluation keys are fixed.
SIGTERM/SIGINT finish the running chunk, save a checkpoint and exit cleanly.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import io
import json
import logging
import os
import re
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import jax
import numpy as np
import yaml

from skill_mjx import checkpoint, distributed, envs, tblog
from skill_mjx.config import Config, ConfigError, from_dict, read_file
from skill_mjx.cpuhang import cpu_hang_warning
from skill_mjx.evaluation import compile_evaluator
from skill_mjx.learner import Learner, TrainState, hparams_from, make_train_step
from skill_mjx.metrics import MetricsWriter, Progress, to_python
from skill_mjx.parallel import gather, local, unshard


@dataclasses.dataclass
class RunResult:
    learner: Learner
    state: TrainState
    history: list[dict]
    evals: list[dict]
    run_dir: Path | None
    interrupted: bool = False  # stopped by a signal (checkpoint saved)
    time_limited: bool = False  # stopped at ``time_limit_s`` (final evaluation and checkpoint saved)


class CheckpointSaveError(checkpoint.CheckpointError):
    """A checkpoint could not be written (e.g. the disk is full); training stopped, older checkpoints are intact."""


_ABANDONED_WRITES = False  # a save failed: orbax's abandoned writes may still call back (see below)
OWNS_STDERR = False  # set by `python -m skill_mjx`: the process may silence native writes to fd 2


def abandoned_writes() -> bool:
    """Whether a checkpoint save failed in this process (`python -m skill_mjx` then exits hard)."""
    return _ABANDONED_WRITES


_FD2_SILENCED = False  # fd 2 points at /dev/null, sys.stderr at a filtered dup of the real stderr

_ECHO_FRAGMENTS = re.compile(
    r"Traceback \(most recent call last\):|File \"[^\"]*asyncio[/\\]base_events\.py\", line \d+, in "
    r"(?:call_soon_threadsafe|_check_closed)|self\._check_closed\(\)|raise RuntimeError\('Event loop is closed'\)|"
    r"RuntimeError|Event loop is closed")


def _echo_only(line: str) -> bool:
    """A line made only of pieces of the closed-loop echoes (they arrive interleaved mid-line, so
    "RuntimeError" and its ": " may be split apart: what is left may be colons and blanks)."""
    return not _ECHO_FRAGMENTS.sub("", line).replace(":", "").strip()


def _without_closed_loop_echoes(text: str) -> str:
    """Drop the tracebacks that end in "RuntimeError: Event loop is closed" (abandoned writes)."""
    out, block = [], []
    for line in text.splitlines(keepends=True):
        if block:
            block.append(line)
            if not line.startswith((" ", "\t")):  # the traceback's last line: the exception
                if line.strip() != "RuntimeError: Event loop is closed":
                    out.extend(block)
                block = []
        elif line.startswith("Traceback (most recent call last):"):
            block = [line]
        else:
            out.append(line)
    return "".join(out + block)


def _without_echo_fragments(text: str) -> str:
    return "".join(line for line in text.splitlines(keepends=True) if not _echo_only(line))


class _EchoFilter(io.TextIOBase):
    """sys.stderr after a failed save: lines are assembled per writing thread (the writer threads
    print their tracebacks piecewise, interleaved), and a whole line passes unless it is only echo
    fragments; a thread's unfinished last line is held."""

    def __init__(self, stream):
        self._stream, self._bufs, self._lock = stream, {}, threading.Lock()

    def write(self, text: str) -> int:
        me = threading.get_ident()
        with self._lock:
            *lines, self._bufs[me] = (self._bufs.get(me, "") + text).split("\n")
            for line in lines:
                if not _echo_only(line):
                    self._stream.write(line + "\n")
        return len(text)

    def flush(self) -> None:
        self._stream.flush()

    def fileno(self) -> int:
        return self._stream.fileno()

    def isatty(self) -> bool:
        return self._stream.isatty()


def _silence_fd2(real: int) -> None:
    """fd 2 -> /dev/null (tensorstore's native prints); sys.stderr -> `real` (a dup of the real
    stderr) through `_EchoFilter`."""
    global _FD2_SILENCED
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 2)
    os.close(null)
    sys.stderr = _EchoFilter(os.fdopen(real, "w", buffering=1))
    _FD2_SILENCED = True


@contextlib.contextmanager
def _stderr_held():
    """Around a save in `python -m skill_mjx`: fd 2 goes to a temporary file and is replayed after
    the save without the "Event loop is closed" echoes of a failed save's abandoned writes, which
    start while the save is still failing. On failure the echo filters go up before anything is
    replayed, and fd 2 stays silenced for the rest of the process."""
    if not OWNS_STDERR or _FD2_SILENCED:
        yield
        return
    sys.stderr.flush()
    real = os.dup(2)
    held = tempfile.TemporaryFile()
    os.dup2(held.fileno(), 2)
    ok = False
    try:
        yield
        ok = True
    finally:
        sys.stderr.flush()
        if ok:
            os.dup2(real, 2)
            os.close(real)
        else:
            _install_echo_filters()
            _silence_fd2(real)
        held.seek(0)
        text = _without_closed_loop_echoes(held.read().decode(errors="replace"))
        held.close()
        if not ok:
            text = _without_echo_fragments(text)
        if text:
            sys.stderr.write(text)
            sys.stderr.flush()


def _install_echo_filters() -> None:
    """Logging of asyncio/absl off and the three exception hooks skip "Event loop is closed"."""
    global _ABANDONED_WRITES
    _ABANDONED_WRITES = True
    for name in ("asyncio", "absl"):
        logging.getLogger(name).setLevel(logging.CRITICAL)

    def closed_loop(exc) -> bool:
        return isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"

    # unraisable errors, orbax's writer threads, and a C callback's error printed through PyErr_Print
    for owner, name, exc_of in ((sys, "unraisablehook", lambda a: a[0].exc_value),
                                (threading, "excepthook", lambda a: a[0].exc_value),
                                (sys, "excepthook", lambda a: a[1])):
        hook = getattr(owner, name)
        if getattr(hook, "skill_mjx_quiet", False):
            continue

        def quiet(*args, hook=hook, exc_of=exc_of):
            if not closed_loop(exc_of(args)):
                hook(*args)

        quiet.skill_mjx_quiet = True
        setattr(owner, name, quiet)


def _quiet_abandoned_writes() -> None:
    """After a failed save, orbax/tensorstore finish its other parallel writes in the background: asyncio
    logs their errors as "never retrieved", absl logs orbax's, and callbacks reaching the closed event
    loop raise "Event loop is closed" (as unraisable, in orbax's writer threads, or printed by
    tensorstore's threads). `CheckpointSaveError` reports the failure once; these echoes of it are
    silenced for the rest of the process (in `python -m skill_mjx`, fd 2 too: see `_stderr_held`)."""
    _install_echo_filters()
    if OWNS_STDERR and not _FD2_SILENCED:
        sys.stderr.flush()
        _silence_fd2(os.dup(2))


def per_task(sums, counts):
    """Per-task means of chunk sums (None for a task without a finished episode)."""
    return [float(s / c) if c > 0 else None for s, c in zip(sums, counts)]


def chunk_record(m: dict) -> dict:
    """A chunk's acting sums (`Learner.step`'s) as the log's per-task means: return and success per
    finished episode, env/<name> (the env's other per-step metrics, e.g. the arm's env/grasped) per
    step; every other entry as it is."""
    out = {"return": per_task(m["return_sum"], m["episodes"]), "success": per_task(m["success_sum"], m["episodes"])}
    for k, v in m.items():
        if k.startswith("env/") and k.endswith("_sum"):
            out[k[: -len("_sum")]] = per_task(v, m["task_steps"])
        elif k not in ("return_sum", "success_sum", "task_steps"):
            out[k] = v
    return out


def make_run_dir(config: Config) -> Path:
    name = config.run_name or f"{config.task}-{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir = Path(config.run_dir) / name
    if run_dir.exists():
        raise ConfigError(f"run folder {run_dir} exists already; pick another run_name or resume it")
    try:
        run_dir.mkdir(parents=True)
    except (OSError, ValueError) as e:  # ValueError: a NUL byte in the name
        raise ConfigError(f"cannot create run folder {run_dir}: {e}") from e
    write_run_config(run_dir, config)
    return run_dir


def write_run_config(run_dir: Path, config: Config) -> None:
    """The resolved config, written atomically."""
    tmp = Path(run_dir) / ".config.yaml.tmp"
    tmp.write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    os.replace(tmp, Path(run_dir) / "config.yaml")


def read_run_config(run_dir: str | Path) -> Config:
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"{run_dir} is not a run folder (no config.yaml)")
    return from_dict(read_file(path))  # data only; a garbled file is a ConfigError


def build_learner(config: Config, env, donate: bool = True, devices=None):
    """(config with ``devices`` resolved, learner): one device, or `skill_mjx.parallel` over
    ``config.devices`` devices (0 = all; `devices` picks them explicitly).

    Over several processes (`jax.distributed`) "all" are every process's devices, and a run must
    use all of them (``devices: 0``): each process steps the shards on its own devices."""
    processes = jax.process_count()
    if processes > 1 and devices is None and config.devices not in (0, len(jax.devices())):
        raise ConfigError(f"devices={config.devices} in a run of {processes} processes; use devices: 0 "
                          f"(DEVICES=all: the {len(jax.devices())} devices of all processes)")
    if config.devices == 1 and devices is None:
        return config, make_train_step(config, env, donate=donate)
    from skill_mjx.parallel import make_sharded_train_step

    visible = jax.devices()
    want = config.devices or len(visible)
    if devices is None:
        if want > len(visible):
            raise ConfigError(f"devices={want} but only {len(visible)} {visible[0].platform} device(s) are visible")
        devices = visible[:want]
    config = config.replace(devices=want)
    if want == 1:  # devices=0 on a one-device machine
        return config, make_train_step(config, env, donate=donate)
    return config, make_sharded_train_step(config, env, shards=want, devices=devices, donate=donate)


def restore_run(run_dir: str | Path, step: int | None = None, env=None, donate: bool = True):
    """A run folder's learner and restored state: (learner, state, config, env, step), step the
    checkpoint's (the newest valid one when `step` is None).

    The one place that rebuilds a run from its config.yaml and checkpoint
    (transfer, plots and the API go through it). env: the env the run trained
    on when it is not the registered ``config.task`` (a transfer run's skill
    env); donate=False keeps the returned state usable after a learner step.
    A data-parallel run is restored on this process's first device (its
    shards vmapped) and returned as shard 0's state and learner.
    """
    cfg = read_run_config(run_dir)
    env = envs.for_config(cfg) if env is None else env
    _, learner = build_learner(cfg, env, donate=donate, devices=jax.local_devices()[:1] if cfg.devices > 1 else None)
    init = lambda: learner.init(jax.random.PRNGKey(cfg.seed), hparams_from(cfg))  # noqa: E731
    state, meta = checkpoint.restore(run_dir, jax.eval_shape(init), cfg, step=step, fill=init)  # fill: a lean copy's
    if cfg.devices > 1:
        learner, state = learner.learner, unshard(state)
    return learner, state, cfg, env, meta["step"]


def _cut_jsonl(path: Path, keep: int) -> list[dict]:
    """Keep the first `keep` records of a JSONL file (atomically) and of its CSV twin."""
    # Only the first `keep` lines are parsed: a line torn by a kill after the checkpoint is dropped.
    lines = [line for line in path.read_text().splitlines() if line.strip()][:keep] if path.exists() else []
    records = [json.loads(line) for line in lines]
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in records))
    os.replace(tmp, path)
    csv = path.with_suffix(".csv")
    if csv.exists():
        lines = csv.read_text().splitlines(keepends=True)[: keep + 1] if keep else []
        tmp = csv.with_suffix(".csv.tmp")
        tmp.write_text("".join(lines))
        os.replace(tmp, csv)
    return records


class StopFlag:
    """SIGTERM/SIGINT set a flag; the loop saves and exits after the running chunk.

    Flags nest: one entered inside another (a script's flag around a training loop's) takes on a signal
    the outer one already holds, so the loop stops after its first chunk, and hands the outer one a signal
    that came while it was in force, so the script sees every signal, one in the last chunk included."""

    def __init__(self):
        self.signal = None
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                continue
            if (outer := _flag_of(self._old[sig])) is not None and self.signal is None:
                self.signal = outer.signal
        return self

    def _handle(self, signum, frame):
        self.signal = signum

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
            if (outer := _flag_of(old)) is not None and outer.signal is None:
                outer.signal = self.signal


def _flag_of(handler) -> "StopFlag | None":
    """The StopFlag whose handler this is, or None (the default handler, a user's own)."""
    flag = getattr(handler, "__self__", None)
    return flag if isinstance(flag, StopFlag) else None


def train(
    config: Config,
    *,
    env=None,
    write: bool = True,
    verbose: bool = True,
    num_chunks: int | None = None,
    run_dir: str | Path | None = None,
    resume: bool = False,
) -> RunResult:
    """Train `config` to ``total_env_steps`` (or `num_chunks` chunks).

    env: the task to train on (default: the registered ``config.task``).
    run_dir + resume: continue that run from its newest valid checkpoint.
    Everything that can fail on bad input fails before a run folder is created.

    Over several processes (`jax.distributed`) every process runs this loop on its own shards;
    process 0 alone creates the run folder, writes metrics and checkpoints, evaluates and prints
    (resuming, every process reads the checkpoint: the run folder must be on a shared file system).
    """
    env = env if env is not None else envs.for_config(config)
    config, learner = build_learner(config, env)
    multi, lead = jax.process_count() > 1, distributed.is_writer()
    if lead and (warning := cpu_hang_warning(env, config.num_envs // config.devices)):
        print(warning, file=sys.stderr, flush=True)
    writes, verbose = write and lead, verbose and lead
    one = unshard if config.devices > 1 else (lambda x: x)  # noqa: E731  (params are the same on every shard)
    episode_length = config.episode_length or env.episode_length
    evaluate = compile_evaluator(learner.nets, env, episode_length, config.eval_episodes, config.eval_samples)
    state = learner.init(jax.random.PRNGKey(config.seed), hparams_from(config))
    start_chunk, history, evals = 0, [], []
    if resume:
        run_dir = Path(run_dir)
        if checkpoint.list_checkpoints(run_dir):
            on = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), state)
            # on the state's devices (all processes' shards); a lean copy's replay, envs and acting state are the init's
            state, meta = checkpoint.restore(run_dir, on, config, fill=state)
            start_chunk = int(meta["extra"]["chunk"])
            if verbose:
                print(f"resuming {run_dir} from checkpoint {meta['step']} (chunk {start_chunk})", flush=True)
        if writes:
            history = _cut_jsonl(run_dir / "metrics.jsonl", start_chunk)
            evals = _cut_jsonl(run_dir / "eval.jsonl", int(meta["extra"]["evals"]) if start_chunk else 0)
    elif write:  # process 0 makes the folder; the others learn whether it could
        run_dir = distributed.lead_does(lambda: make_run_dir(config) if run_dir is None else Path(run_dir), ConfigError,
                                        ConfigError("process 0 could not create the run folder (its error says why)")) or run_dir
    writer = MetricsWriter(run_dir) if writes else None
    eval_writer = MetricsWriter(run_dir, "eval") if writes else None
    writer, eval_writer = tblog.with_tensorboard(writer, eval_writer, env.task_names)  # + TensorBoard event files

    # env steps of the underlying task per chunk (a transfer macro step is z_period task steps)
    per_chunk = learner.env_steps_per_chunk * getattr(env, "steps_per_action", 1)
    n_chunks = num_chunks if num_chunks is not None else max(1, -(-config.total_env_steps // per_chunk))
    eval_period = max(1, config.eval_every // per_chunk) if config.eval_every else n_chunks
    ckpt_period = max(1, config.checkpoint_every // per_chunk) if config.checkpoint_every else n_chunks
    progress = Progress(n_chunks * per_chunk, env.task_names)
    eval_key = jax.random.PRNGKey(10_000 + config.seed)
    last_eval = ""

    def save(chunk: int):
        if not write:
            return
        # several processes: every one gathers all shards to its host (a collective), process 0
        # writes them, and all learn whether it could
        tree = gather(state) if multi else state
        distributed.lead_does(lambda: write_checkpoint(chunk, tree), CheckpointSaveError,
                              CheckpointSaveError(f"process 0 could not save checkpoint {chunk * per_chunk} "
                                                  f"(its error says why); training stopped after chunk {chunk}"))

    def write_checkpoint(chunk: int, state):
        absl_logger = logging.getLogger("absl")  # orbax logs its own traceback of a failed write
        level = absl_logger.level
        absl_logger.setLevel(logging.CRITICAL)
        failed = False
        try:
            with _stderr_held():
                checkpoint.save(run_dir, chunk * per_chunk, state, config,
                                extra={"chunk": chunk, "evals": len(evals)}, keep=config.checkpoint_keep)
        except Exception as e:  # OSError from our writes; tensorstore errors (ValueError) from orbax's
            failed = True
            _quiet_abandoned_writes()
            full = (isinstance(e, OSError) and e.errno == errno.ENOSPC) or "No space left on device" in str(e)
            first = (str(e).strip().splitlines() or [""])[0][:300]
            reason = "no space left on device" if full else f"{type(e).__name__}: {first}"
            kept = checkpoint.list_checkpoints(run_dir)
            raise CheckpointSaveError(
                f"could not save checkpoint {chunk * per_chunk} in {checkpoint.checkpoint_dir(run_dir)} ({reason}); "
                f"training stopped after chunk {chunk}; newest intact checkpoint: {kept[-1] if kept else 'none'}"
            ) from e
        finally:
            if not failed:  # after a failure it stays quiet (see _quiet_abandoned_writes)
                absl_logger.setLevel(level)

    def run_eval(steps: int) -> str:
        ev = jax.device_get(evaluate(one(state.params), one(state.norm), eval_key))
        ev_record = to_python({"env_steps": steps, "success": ev["success"], "return": ev["return"]})
        evals.append(ev_record)
        if eval_writer:
            eval_writer.write(ev_record)
        return "eval success " + " ".join(f"{s:.2f}" for s in ev_record["success"])

    interrupted = time_limited = False
    t_loop = time.perf_counter()
    with StopFlag() as stop:
        for c in range(start_chunk, n_chunks):
            t0 = time.perf_counter()
            state, m = learner.step(state)
            m = jax.device_get(m)
            dt = time.perf_counter() - t0
            steps = (c + 1) * per_chunk
            record = to_python({
                "env_steps": steps,
                "updates": int(np.asarray(local(state.updates)).reshape(-1)[0]),
                "chunk_seconds": dt,
                "env_steps_per_s": per_chunk / dt,
                **chunk_record(m),
            })
            history.append(record)
            if writer:
                writer.write(record)
            time_limited = out_of_time(config, t_loop) and c + 1 < n_chunks  # every process stops after the same chunk
            last = c + 1 == n_chunks or time_limited
            if lead and ((c + 1) % eval_period == 0 or last):
                last_eval = run_eval(steps)
            if verbose:
                progress.report(steps, record["env_steps_per_s"] if c > start_chunk else None, record["return"],
                                record["success"], last_eval)
            stopping = distributed.any_process(stop.signal is not None)  # all processes stop after the same chunk
            if (c + 1) % ckpt_period == 0 or last or stopping:
                save(c + 1)
            if time_limited and not stopping:
                if verbose:
                    print(f"time limit of {config.time_limit_s:g} s reached after chunk {c + 1} ({steps:,} env steps); "
                          "final evaluation and checkpoint saved", flush=True)
                break
            if stopping:
                interrupted = True
                if verbose:
                    by = f"signal {stop.signal}" if stop.signal is not None else "a signal to another process"
                    print(f"stopped by {by} after chunk {c + 1}; checkpoint saved", flush=True)
                break
    # A SIGINT (Ctrl-C, `timeout -s INT`) stop also evaluates the stopped policy, after the checkpoint
    # and outside the signal handler, so a second Ctrl-C skips it (the CLI's one-line interrupt). It is
    # not in the checkpoint's count of evaluations: a resumed run drops it and evaluates on schedule.
    # SIGTERM (a scheduler's preemption) exits at once.
    if lead and interrupted and stop.signal == signal.SIGINT and not (evals and evals[-1]["env_steps"] == steps):
        if verbose:
            print(f"evaluating the policy at chunk {c + 1} (Ctrl-C again skips it)", flush=True)
        line = run_eval(steps)
        if verbose:
            print(f"final {line} ({steps:,} env steps)", flush=True)
    return RunResult(learner, state, history, evals, run_dir, interrupted, time_limited)


def out_of_time(config: Config, t_start: float) -> bool:
    """Whether the loop begun at `t_start` (perf_counter) has run ``time_limit_s`` or longer; decided on
    all processes together (a collective when a limit is set), so that they stop after the same chunk."""
    return bool(config.time_limit_s) and distributed.any_process(time.perf_counter() - t_start >= config.time_limit_s)


def final_success(result: RunResult) -> np.ndarray:
    return np.asarray(result.evals[-1]["success"])

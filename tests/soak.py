"""Kill-and-resume soak: SIGKILL a point-mass `pretrain` at random moments, resume it each time, and
check that nothing is ever lost beyond one checkpoint interval and that the end result is
bit-identical to a run that was never interrupted.

    python tests/soak.py [--kills 20] [--graceful 4] [--seed S] [--chunks N] [--workdir DIR] [--json FILE]
    make soak ARGS="--kills 50"

Each interruption picks a moment (`MODES`): during start-up (imports, tracing, restoring), right
after a chunk, in the middle of a checkpoint save (a ``.tmp-*`` folder is seen under checkpoints/),
or while an old checkpoint is pruned (a ``.trash-*`` folder is seen). ``--graceful`` adds SIGTERM
and SIGINT stops (alternating), each of which must save and exit with status 0.

After every interruption: every listed checkpoint passes every integrity check (no warning), the
next ``--resume`` restores the newest one without falling back, and at most one checkpoint
interval (``checkpoint_every``) of finished chunks was lost. At the end: the final state equals
the uninterrupted reference leaf by leaf (CPU, bit-exact), and metrics.jsonl, metrics.csv and
eval.jsonl equal the reference's except the timing fields.

tests/test_faults.py runs the short version (3 kills) in CI with the same functions.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import random
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import fast_pointmass
from helpers import CHUNK, ROOT, TINY, subprocess_env

# The runs train the point mass's pure-JAX twin (tests/fast_pointmass.py: what is killed is the trainer,
# not the physics; each process traces and compiles ~3 s and ~11 s less) with the left-right point
# mass's settings; every process imports it through SKILL_MJX_TASK_MODULES, as a task of one's own.
TASK = fast_pointmass.NAME
SETTINGS = ROOT / "experiments" / "pointmass-leftright.yaml"
TIMING = ("chunk_seconds", "env_steps_per_s")
MODES = ("startup", "chunk", "save", "prune")
RESUMING = re.compile(r"^resuming .* from checkpoint (\d+) \(chunk (\d+)\)$")
STOPPED = re.compile(r"^stopped by signal (\d+) after chunk (\d+); checkpoint saved$")
PROGRESS = re.compile(r"^\[\s*[\d.]+%\] steps ([\d,]+)/")


def _overrides(run_dir: Path, chunks: int, *extra: str) -> list[str]:
    return [*TINY, f"total_env_steps={chunks * CHUNK}", f"checkpoint_every={CHUNK}", f"run_dir={run_dir.parent}",
            f"run_name={run_dir.name}", *extra]


def pretrain_args(run_dir: Path, chunks: int, *extra: str) -> list[str]:
    return ["pretrain", "--task", TASK, "--config", str(SETTINGS), *_overrides(run_dir, chunks, *extra)]


class Proc:
    """`python -m skill_mjx ARGS` with stdout/stderr collected line by line in the background."""

    def __init__(self, args: list[str], prefix: list[str] | None = None):
        self.args = args
        self.started = time.monotonic()
        self.popen = subprocess.Popen([sys.executable, *(prefix or ["-m", "skill_mjx"]), *args], cwd=ROOT,
                                      env={**subprocess_env(), **fast_pointmass.ENV}, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True)
        self.out: list[str] = []
        self.err: list[str] = []
        self.first_progress: float | None = None
        self._threads = [threading.Thread(target=self._pump, args=(s, d), daemon=True)
                         for s, d in ((self.popen.stdout, self.out), (self.popen.stderr, self.err))]
        for t in self._threads:
            t.start()

    def _pump(self, stream, dest):
        for line in stream:
            if dest is self.out and self.first_progress is None and PROGRESS.match(line):
                self.first_progress = time.monotonic() - self.started
            dest.append(line.rstrip("\n"))

    @property
    def progress(self) -> int:
        return sum(1 for line in self.out if PROGRESS.match(line))

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait_progress(self, n: int, timeout: float = 600) -> bool:
        """Until `n` progress lines were printed (True) or the process ended (False)."""
        deadline = time.monotonic() + timeout
        while self.progress < n:
            if not self.alive() or time.monotonic() > deadline:
                return self.progress >= n
            time.sleep(0.005)
        return True

    def signal(self, sig: int) -> None:
        if self.alive():
            self.popen.send_signal(sig)

    def finish(self, timeout: float = 600) -> int:
        try:
            rc = self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            rc = self.popen.wait()
            self.err.append(f"[harness: killed after {timeout} s]")
        for t in self._threads:
            t.join(10)
        return rc

    def describe(self) -> str:
        return (f"args: {' '.join(self.args)}\n--- stdout\n" + "\n".join(self.out[-20:])
                + "\n--- stderr\n" + "\n".join(self.err[-40:]))


def run_cli(args: list[str], timeout: float = 600) -> tuple[int, list[str], list[str]]:
    p = Proc(args)
    rc = p.finish(timeout)
    return rc, p.out, p.err


# ------------------------------------------------------------------- state checks


def tiny_config(run_dir: Path, chunks: int, *extra: str):
    """The Config that `pretrain_args(run_dir, chunks, *extra)` resolves to (SETTINGS + overrides)."""
    from skill_mjx.cli import _config_for

    return _config_for(TASK, str(SETTINGS), _overrides(run_dir, chunks, *extra))


def restore_target(cfg):
    """(config, abstract TrainState) for `checkpoint.restore` (traces init once; compiles nothing)."""
    import jax

    from skill_mjx import envs
    from skill_mjx.learner import hparams_from, make_train_step

    learner = make_train_step(cfg, envs.make(cfg.task))
    return cfg, jax.eval_shape(lambda: learner.init(jax.random.PRNGKey(cfg.seed), hparams_from(cfg)))


def check_all_checkpoints(run_dir: Path, cfg, target) -> list[int]:
    """Every listed checkpoint passes every check (files, checksums, structure) without a warning."""
    from skill_mjx import checkpoint

    steps = checkpoint.list_checkpoints(run_dir)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for step in steps:
            _, meta = checkpoint.restore(run_dir, target, cfg, step=step)
            assert meta["step"] == step and meta["extra"]["chunk"] * CHUNK == step, meta["extra"]
    return steps


def leftovers(run_dir: Path, prefix: str) -> set[str]:
    ckdir = run_dir / "checkpoints"
    return {p.name for p in ckdir.iterdir() if p.name.startswith(prefix)} if ckdir.is_dir() else set()


def count_lines(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.strip()) if path.exists() else 0


def _strip(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def _csv_rows(path: Path):
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def assert_same_run(reference: Path, run_dir: Path, cfg, target) -> int:
    """Final states equal leaf by leaf (dtype and bits); metrics files equal except timing. Returns #leaves."""
    import jax
    import numpy as np

    from skill_mjx import checkpoint
    from skill_mjx.metrics import read_jsonl

    final = max(checkpoint.list_checkpoints(reference))
    assert max(checkpoint.list_checkpoints(run_dir)) == final
    a, _ = checkpoint.restore(reference, target, cfg, step=final)
    b, _ = checkpoint.restore(run_dir, target, cfg, step=final)
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b) and len(la) == len(lb)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(a)[0]]
    for path, x, y in zip(paths, la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, path
        assert x.tobytes() == y.tobytes(), f"leaf {path} differs"
    ref_m, run_m = read_jsonl(reference / "metrics.jsonl"), read_jsonl(run_dir / "metrics.jsonl")
    assert len(ref_m) == len(run_m) == final // CHUNK
    assert _strip(ref_m) == _strip(run_m), "metrics.jsonl differs"
    assert read_jsonl(reference / "eval.jsonl") == read_jsonl(run_dir / "eval.jsonl"), "eval.jsonl differs"
    assert _csv_rows(reference / "metrics.csv") == _csv_rows(run_dir / "metrics.csv"), "metrics.csv differs"
    assert _csv_rows(reference / "eval.csv") == _csv_rows(run_dir / "eval.csv"), "eval.csv differs"
    return len(la)


# ---------------------------------------------------------------------- campaign


def _interrupt(proc: Proc, run_dir: Path, mode: str, rng: random.Random, startup_s: float) -> str | None:
    """Wait for the moment `mode` picks, then SIGKILL. Returns the moment hit, or None if it finished first."""
    base = proc.progress
    if mode == "startup":
        deadline = time.monotonic() + rng.uniform(0.0, startup_s)  # at the latest when the first chunk is done
        while time.monotonic() < deadline and proc.alive() and proc.progress == base:
            time.sleep(0.002)
        hit = "startup" if proc.progress == base else "chunk"
    elif mode == "chunk":  # after the 2nd or 3rd chunk of this process: a checkpoint of it exists
        if not proc.wait_progress(base + rng.choice([2, 3])):
            return None
        time.sleep(rng.uniform(0.0, 0.3))
        hit = "chunk"
    else:  # save / prune: poll the checkpoint folder for a save or a prune in progress
        prefix = ".tmp-" if mode == "save" else ".trash-"
        before = leftovers(run_dir, prefix)
        proc.wait_progress(base + rng.choice([1, 2, 3]))  # mostly not the first save: an older one exists
        hit, limit = "chunk", base + 4  # give up after a few chunks and kill anyway
        while proc.alive() and proc.progress < limit:
            if leftovers(run_dir, prefix) - before:
                time.sleep(rng.uniform(0.0, 0.05) if mode == "save" else 0.0)
                hit = mode
                break
            time.sleep(0.001)
    if not proc.alive():
        return None
    proc.signal(signal.SIGKILL)
    proc.finish()
    return hit


def _check_resume(proc: Proc, launch: dict | None, stats: dict) -> None:
    """The process that just ended resumed from the newest checkpoint listed at its launch (if it got that far)."""
    if launch is None:
        return
    resumed = [m for m in map(RESUMING.match, proc.out) if m]
    saved, done, event = launch["saved"], launch["done"], launch["event"]
    if not saved:
        assert not resumed, proc.describe()
        chunk = 0
    elif resumed:
        step, chunk = int(resumed[0].group(1)), int(resumed[0].group(2))
        assert step == max(saved) and chunk * CHUNK == step, f"resumed from {step}, newest intact is {max(saved)}"
        stats["restored"] += 1
    else:
        assert proc.progress == 0, f"checkpoints {saved} exist but the run did not resume\n{proc.describe()}"
        return  # killed before it restored anything
    assert not any("warning" in line for line in proc.err), f"fell back\n{proc.describe()}"
    lost = done - chunk
    assert 0 <= lost <= 1, f"lost {lost} finished chunks; checkpoint_every is one chunk"
    stats["lost_chunks"].append(lost)
    event["resumed_chunk"] = chunk


def campaign(root: Path, kills: int, graceful: int = 0, chunks: int | None = None,
             seed: int = 0, modes: list[str] | None = None, target=None, log=print) -> dict:
    """Interrupt one run `kills` times (SIGKILL) plus `graceful` times (SIGTERM/SIGINT), resuming after each.

    `modes`: the moment of each SIGKILL in order (default: random, every mode at least once).
    `target`: (config, abstract state) from `restore_target`, to check every checkpoint after each kill.
    Raises AssertionError on the first broken guarantee; returns the figures. The finished run is
    ``root/interrupted``; compare it with an uninterrupted one with `assert_same_run`.
    """
    rng = random.Random(seed)
    if modes is None:
        modes = [MODES[i % len(MODES)] for i in range(kills)]
        rng.shuffle(modes)
    events = [("kill", m) for m in modes[:kills]]
    for i in range(graceful):
        events.insert(rng.randrange(len(events) + 1), ("term" if i % 2 == 0 else "int", None))
    chunks = chunks or 3 * len(events) + 6
    run_dir = root / "interrupted"
    cfg, tgt = target if target is not None else (None, None)
    stats = {"kills": 0, "graceful": 0, "moments": {m: 0 for m in MODES}, "resumes": 0, "restored": 0, "lost_chunks": [],
             "checkpoints_checked": 0, "events": []}
    startup_s = 20.0
    t0 = time.monotonic()
    procs = [Proc(pretrain_args(run_dir, chunks))]
    try:
        _run_events(procs, events, run_dir, chunks, cfg, tgt, rng, stats, startup_s, t0, log)
    finally:
        if procs[-1].alive():  # a broken guarantee: leave no process behind
            procs[-1].popen.kill()
            procs[-1].finish()
    stats["chunks"] = chunks
    stats["seconds"] = round(time.monotonic() - t0, 1)
    return stats


def _run_events(procs, events, run_dir, chunks, cfg, tgt, rng, stats, startup_s, t0, log):
    from skill_mjx import checkpoint

    proc, launch = procs[-1], None
    for n, (kind, mode) in enumerate(events, 1):
        if kind == "kill":
            hit = _interrupt(proc, run_dir, mode, rng, startup_s)
            if hit is None:
                raise AssertionError(f"the run finished before interruption {n}; use more --chunks\n{proc.describe()}")
            assert proc.popen.returncode == -signal.SIGKILL, proc.describe()
            stats["kills"] += 1
            stats["moments"][hit] += 1
        else:
            sig = signal.SIGTERM if kind == "term" else signal.SIGINT
            if not proc.wait_progress(proc.progress + 1):
                raise AssertionError(f"the run finished before a {sig.name}\n{proc.describe()}")
            proc.signal(sig)
            rc = proc.finish()
            assert rc == 0, f"{sig.name}: exit status {rc}\n{proc.describe()}"
            stopped = [m for m in map(STOPPED.match, proc.out) if m]
            assert stopped and int(stopped[-1].group(1)) == sig, proc.describe()
            chunk = int(stopped[-1].group(2))
            assert max(checkpoint.list_checkpoints(run_dir)) == chunk * CHUNK, "no checkpoint where it stopped"
            assert count_lines(run_dir / "metrics.jsonl") == chunk, "metrics.jsonl does not end at the checkpoint"
            stats["graceful"] += 1
            hit = sig.name
        _check_resume(proc, launch, stats)
        if proc.first_progress is not None:
            startup_s = proc.first_progress
        done = count_lines(run_dir / "metrics.jsonl")
        saved = check_all_checkpoints(run_dir, cfg, tgt) if tgt is not None else checkpoint.list_checkpoints(run_dir)
        stats["checkpoints_checked"] += len(saved)
        event = {"signal": kind, "moment": hit, "chunks_done": done, "checkpoints": saved,
                 "t": round(time.monotonic() - t0, 1)}
        stats["events"].append(event)
        log(f"  {n:2d} {kind:4s} at {hit:8s} {event['t']:7.1f} s: {done:2d} chunks done, checkpoints {saved}")
        if (run_dir / "config.yaml").is_file():
            proc = Proc(["pretrain", "--resume", "--run", str(run_dir)])
            stats["resumes"] += 1
        else:  # the first process died before it created its run folder: nothing to resume
            assert not run_dir.exists(), f"{run_dir} exists without config.yaml"
            proc = Proc(pretrain_args(run_dir, chunks))
        procs.append(proc)
        launch = {"saved": saved, "done": done, "event": event}
    rc = proc.finish()
    assert rc == 0, f"the final resume failed ({rc})\n{proc.describe()}"
    _check_resume(proc, launch, stats)
    assert not [line for line in proc.err if line.strip()], proc.describe()
    assert not leftovers(run_dir, ".tmp-") and not leftovers(run_dir, ".trash-"), "a save's leftovers remain"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20, help="SIGKILLs (default 20)")
    ap.add_argument("--graceful", type=int, default=4, help="SIGTERM/SIGINT stops, alternating (default 4)")
    ap.add_argument("--chunks", type=int, default=None, help="run length in chunks of 100 env steps (default 3 per interruption + 6)")
    ap.add_argument("--seed", type=int, default=None, help="harness seed (default: random, printed)")
    ap.add_argument("--workdir", default=None, help="where the runs go (default: a fresh temporary folder)")
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    args = ap.parse_args(argv)
    import tempfile

    seed = args.seed if args.seed is not None else random.SystemRandom().randrange(2**31)
    root = Path(args.workdir or tempfile.mkdtemp(prefix="skill_mjx-soak-"))
    root.mkdir(parents=True, exist_ok=True)
    chunks = args.chunks or 3 * (args.kills + args.graceful) + 6
    print(f"soak: {args.kills} SIGKILLs + {args.graceful} SIGTERM/SIGINT, {chunks} chunks, seed {seed}, in {root}", flush=True)
    t0 = time.monotonic()
    ref = Proc(pretrain_args(root / "reference", chunks))  # uninterrupted, alongside the campaign
    try:
        target = restore_target(tiny_config(root / "reference", chunks))
        stats = campaign(root, args.kills, args.graceful, chunks, seed, target=target,
                         log=lambda s: print(s, flush=True))
        assert ref.finish() == 0, ref.describe()
        stats["leaves_compared"] = assert_same_run(root / "reference", root / "interrupted", *target)
    except AssertionError as e:
        print(f"FAILED (seed {seed}; replay with --seed {seed}): {e}", flush=True)
        return 1
    finally:
        if ref.alive():
            ref.popen.kill()
            ref.finish()
    stats.update(seed=seed, total_seconds=round(time.monotonic() - t0, 1))
    lost = stats["lost_chunks"]
    print(f"survived {stats['kills']} SIGKILLs ({', '.join(f'{n} {m}' for m, n in stats['moments'].items())}) "
          f"and {stats['graceful']} SIGTERM/SIGINT stops; {stats['resumes']} resumes, none fell back; "
          f"{stats['checkpoints_checked']} checkpoint readings all intact; chunks lost per interruption: "
          f"max {max(lost)}, total {sum(lost)} of {stats['chunks']}; final state equal to the uninterrupted run "
          f"({stats['leaves_compared']} leaves, bit-exact), metrics equal except timing; {stats['total_seconds']} s",
          flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(stats, indent=1))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT / "src"))
    sys.exit(main())

"""Full-state checkpoints: atomic, checksummed, checked against the config.

Layout under ``<run_dir>/checkpoints/``::

    120/                     committed checkpoint (the folder name is the step)
      arrays/                orbax PyTree checkpoint of the non-empty leaves
      meta.json              format version, step, config, signature, extra,
                             leaf paths/shapes/dtypes, file sizes and sha256s,
                             and the state checksum
    .tmp-140-<hex>/          a save in progress (or one that died); never listed
    .trash-100-<hex>/        a pruned or replaced checkpoint being deleted; never listed

Atomicity: a save writes everything into a ``.tmp-*`` folder, fsyncs every
file and folder, and only then renames it to its step name (one atomic
``rename`` on a local POSIX file system). A save killed at any moment leaves
at most a ``.tmp-*`` folder, which is never listed and is removed by the next
save (one writer per run folder); older checkpoints are pruned (``keep``) only
after the new one is in place, by renaming them out of sight before deleting.

Integrity: every file under ``arrays/`` is checked against its recorded size
and sha256 before orbax reads it (a clear message instead of a tensorstore
error), and the restored leaves are checked against `checksum` (sha256 over
every leaf's dtype, shape and bytes in tree order).

`latest_valid` and ``restore(step=None)`` skip newer checkpoints that fail
any check and say so with a `CheckpointWarning` (shown on stderr by default),
e.g. "checkpoint 120 is corrupt (checksum mismatch); falling back to 100".
No pickle anywhere: metadata is JSON, arrays are tensorstore/zarr.

Lean copies (`save_lean_copy`): a checkpoint of a run's state without the
subtrees of `LEAN_DROPPED` (the replay, the envs' states, the acting state:
most of a run's bytes), to carry a run to another machine. Its metadata lists
every leaf, marks the dropped ones, and its checksum covers the kept ones.
``restore(..., fill=...)`` takes the dropped leaves from `fill` (a resume's
fresh init: an empty replay that refills before learning starts again, envs
reset); without `fill` a lean checkpoint is refused with a message saying so.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import uuid
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from skill_mjx.config import Config

FORMAT_VERSION = 4  # 2: flat optimiser states (optax.flatten); 3: HParams.lr_embedding;
# 4: one Adam over all networks, replay packed into one array; older do not restore
LEAN_DROPPED = ("replay", "env_state", "actor")  # TrainState fields a lean copy leaves out (`save_lean_copy`)
_STEP_RE = re.compile(r"^\d+$")
_META = "meta.json"
_ARRAYS = "arrays"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable or corrupt; the message names the path and the problem."""


class IncompatibleCheckpointError(CheckpointError):
    """A checkpoint is intact but does not fit this config or target state."""


class CheckpointWarning(UserWarning):
    """A newer checkpoint was skipped in favour of an older valid one."""


class _Bad(Exception):
    """Internal: one checkpoint failed one check. `problem` reads after "checkpoint 120 ..."."""

    def __init__(self, problem: str, incompatible: bool = False):
        super().__init__(problem)
        self.problem, self.incompatible = problem, incompatible


# Config fields that fix the state's structure and array shapes (and normalize_obs, which changes
# what the saved statistics mean).
SIGNATURE_FIELDS = ("task", "embedding", "latent_dim", "policy_hidden", "q_hidden", "inference_hidden", "inference_action", "num_envs",
                    "replay_capacity", "seq_len", "history", "normalize_obs", "devices")


def signature(config: Config) -> dict[str, Any]:
    """The config values that must match to restore, as JSON types.

    ``grad_clipping`` is ``max_grad_norm > 0``: clipping adds a state to the optimizer chain.
    """
    values = config.to_dict()
    return {**{k: values[k] for k in SIGNATURE_FIELDS}, "grad_clipping": config.max_grad_norm > 0}


def checkpoint_dir(run_dir: str | os.PathLike) -> Path:
    """``<run_dir>/checkpoints``."""
    return Path(run_dir) / "checkpoints"


def list_checkpoints(run_dir: str | os.PathLike) -> list[int]:
    """Steps of the committed checkpoints, ascending (contents not checked)."""
    ckdir = checkpoint_dir(run_dir)
    if not ckdir.is_dir():
        return []
    return sorted(int(p.name) for p in ckdir.iterdir() if _STEP_RE.match(p.name) and p.is_dir())


def at_common_step(run_dirs, attempt, what: str):
    """``attempt(step)`` at the newest checkpoint step that every folder of `run_dirs` holds, then at each
    older one until an attempt does not raise `CheckpointError` (a kill mid-save leaves the newest step in
    some folders only, or one damaged); its result. An `IncompatibleCheckpointError` (the settings, not the
    step) is raised at once. Else raises CheckpointError: `what`, the common steps and each step's problem."""
    common = set.intersection(*(set(list_checkpoints(d)) for d in run_dirs))
    problems = []
    for step in sorted(common, reverse=True):
        try:
            return attempt(step)
        except IncompatibleCheckpointError:
            raise
        except CheckpointError as e:
            problems.append(f"{step}: {e}")
    raise CheckpointError(f"{what} (common steps: {sorted(common) or 'none'}){'; ' if problems else ''}{'; '.join(problems)}")


# ----------------------------------------------------------------------- saving


def _host_leaves(state) -> tuple[list[str], list[np.ndarray]]:
    """Leaf paths and host copies of the leaves of `state`, in tree order."""
    flat = jax.tree_util.tree_flatten_with_path(state)[0]
    paths = [jax.tree_util.keystr(p) for p, _ in flat]
    leaves = jax.device_get([x for _, x in flat])
    out = []
    for path, x in zip(paths, leaves):
        dtype = getattr(x, "dtype", None)
        if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
            raise ValueError(f"leaf {path} is a typed PRNG key; store jax.random.key_data(key) instead")
        out.append(np.asarray(x))
    return paths, out


def _checksum(leaves: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for i, x in enumerate(leaves):
        h.update(f"{i}:{x.dtype.name}:{x.shape};".encode())
        h.update(np.ascontiguousarray(x).reshape(-1).view(np.uint8).data)
    return "sha256:" + h.hexdigest()


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fsync(*paths: Path) -> None:
    """Flush files or folders to disk, so that a rename after this commits durable data."""
    for path in paths:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _remove(path: Path) -> None:
    """Delete a folder by first renaming it to a hidden name, so it never looks half-present."""
    trash = path.parent / f".trash-{path.name}-{uuid.uuid4().hex[:8]}"
    os.rename(path, trash)
    shutil.rmtree(trash, ignore_errors=True)


def save(run_dir: str | os.PathLike, step: int, state, config: Config, extra: dict | None = None,
         keep: int = 3) -> Path:
    """Save the whole pytree `state` as checkpoint `step` (synchronously, atomically); keep the newest `keep`.

    `extra` holds JSON-able host-side values (e.g. the metrics history length).
    Re-saving an existing step replaces it. Returns the committed folder.
    """
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
        raise ValueError(f"step must be a non-negative integer, got {step!r}")
    if keep < 1:
        raise ValueError(f"keep must be >= 1, got {keep}")
    paths, leaves = _host_leaves(state)
    meta = {
        "format_version": FORMAT_VERSION,
        "step": int(step),
        "config": config.to_dict(),
        "signature": signature(config),
        "extra": extra or {},
        "checksum": _checksum(leaves),
        "leaves": [{"path": p, "shape": list(x.shape), "dtype": x.dtype.name} for p, x in zip(paths, leaves)],
        "orbax_version": ocp.__version__,
    }
    try:
        json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint metadata is not JSON-able (check `extra`): {e}") from e
    ckdir = checkpoint_dir(run_dir)
    saved = _write_committed(ckdir, int(step), meta, {f"leaf{i}": x for i, x in enumerate(leaves) if x.size})
    steps = list_checkpoints(run_dir)
    for old in steps[: max(0, len(steps) - keep)]:
        if old != step:
            _remove(ckdir / str(old))
    return saved


def _write_committed(ckdir: Path, step: int, meta: dict, arrays: dict[str, np.ndarray]) -> Path:
    """Checkpoint `step` in `ckdir` from its metadata (without ``files``) and arrays, atomically: written
    into a ``.tmp-*`` folder, every file and folder fsynced, then renamed to the step's name (replacing
    one there). Leftovers of saves that died are removed first (one writer per run). Returns the folder."""
    ckdir.mkdir(parents=True, exist_ok=True)
    for stale in [*ckdir.glob(".tmp-*"), *ckdir.glob(".trash-*")]:
        shutil.rmtree(stale, ignore_errors=True)
    tmp = ckdir / f".tmp-{step}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        _write_arrays(tmp / _ARRAYS, arrays)
        meta = {**meta, "files": {str(f.relative_to(tmp)): {"size": f.stat().st_size, "sha256": file_sha256(f)}
                                  for f in sorted((tmp / _ARRAYS).rglob("*")) if f.is_file()}}
        (tmp / _META).write_text(json.dumps(meta, indent=1, allow_nan=False))
        _fsync(*(Path(d) / f for d, _, files in os.walk(tmp) for f in files), *(Path(d) for d, _, _ in os.walk(tmp)))
        _commit(tmp, ckdir / str(step))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ckdir / str(step)


def _dropped(path: str, prefixes=LEAN_DROPPED) -> bool:
    """Whether leaf `path` (a `jax.tree_util.keystr`) lies in one of the top-level fields `prefixes`."""
    return any(path == f".{f}" or path.startswith((f".{f}.", f".{f}[")) for f in prefixes)


def save_lean_copy(run_dir: str | os.PathLike, dest_dir: str | os.PathLike, step: int | None = None) -> Path:
    """Write checkpoint `step` of `run_dir` (default: the newest valid one) into ``dest_dir``'s checkpoints
    as a lean copy: the same step, config and extra, every leaf but those of `LEAN_DROPPED`, whose
    paths, shapes and dtypes the metadata keeps (marked ``dropped``). Atomic as `save`; a destination
    step that exists is replaced. The source is fully checked first (a corrupt one is not copied); a lean
    copy's lean copy is the same copy.
    Returns the committed folder."""
    src_step, meta, leaves = _newest_valid(run_dir, None, None, step)
    if meta.get("lean"):  # a lean copy's lean copy is itself (repacking a carried folder), checked above
        arrays = {f"leaf{i}": x for i, x in enumerate(leaves) if x is not None and x.size}
        return _write_committed(checkpoint_dir(dest_dir), src_step, meta, arrays)
    keep = [not _dropped(leaf["path"]) for leaf in meta["leaves"]]
    if all(keep):
        raise CheckpointError(f"checkpoint {src_step} of {run_dir} holds none of {', '.join(LEAN_DROPPED)} (not a run's train state)")
    kept = [x for x, k in zip(leaves, keep) if k]
    new = {**meta, "lean": list(LEAN_DROPPED), "checksum": _checksum(kept),
           "leaves": [{**leaf, "dropped": True} if not k else leaf for leaf, k in zip(meta["leaves"], keep)]}
    arrays = {f"leaf{i}": x for i, (x, k) in enumerate(zip(leaves, keep)) if k and x.size}
    return _write_committed(checkpoint_dir(dest_dir), src_step, new, arrays)


def _checkpointer() -> ocp.Checkpointer:
    """Orbax's checkpointer for this process alone: in a run over several processes (`jax.distributed`)
    process 0 writes host arrays by itself and each process reads them by itself, so orbax must not
    wait for the other processes (its default)."""
    if jax.process_count() == 1:
        return ocp.PyTreeCheckpointer()
    me = jax.process_index()
    alone = ocp.options.MultiprocessingOptions(primary_host=me, active_processes={me})
    return ocp.Checkpointer(ocp.PyTreeCheckpointHandler(multiprocessing_options=alone), multiprocessing_options=alone)


def _write_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Orbax writes `arrays` (a flat dict; orbax refuses zero-size arrays) to `path`."""
    if not arrays:
        path.mkdir()
        return
    ckptr = _checkpointer()
    try:
        ckptr.save(Path(path).absolute(), args=ocp.args.PyTreeSave(arrays))  # orbax wants absolute paths
    finally:
        ckptr.close()


def _commit(tmp: Path, final: Path) -> None:
    """Atomically move the finished `tmp` folder to `final` (replacing an old `final`)."""
    if final.exists():
        _remove(final)
    os.rename(tmp, final)
    _fsync(final.parent)


# ---------------------------------------------------------------------- reading


def read_meta(run_dir: str | os.PathLike, step: int) -> dict:
    """The metadata of checkpoint `step`; `CheckpointError` if it is missing or garbled."""
    path = checkpoint_dir(run_dir) / str(int(step))
    try:
        return _read_meta(path)
    except _Bad as e:
        raise CheckpointError(f"checkpoint {step} at {path} {e.problem}") from e


def _read_meta(path: Path) -> dict:
    if not path.is_dir():
        raise _Bad("does not exist")
    try:
        meta = json.loads((path / _META).read_text())
    except FileNotFoundError as e:
        raise _Bad(f"is missing its metadata file {_META}") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _Bad(f"has unreadable metadata ({_META}: {e})") from e
    if not isinstance(meta, dict):
        raise _Bad(f"has malformed metadata ({_META} holds a {type(meta).__name__}, not an object)")
    return meta


_REQUIRED = {"step": int, "signature": dict, "checksum": str, "leaves": list, "files": dict}


def _check_meta(path: Path, meta: dict, config: Config | None) -> None:
    """Format version, then the metadata's own shape, then the step, then the signature against `config`."""
    if meta.get("format_version") != FORMAT_VERSION:
        raise _Bad(f"has format version {meta.get('format_version')!r}; this code reads version {FORMAT_VERSION}")
    bad = [k for k, t in _REQUIRED.items() if not isinstance(meta.get(k), t)]
    if bad:
        raise _Bad(f"has malformed metadata ({_META} lacks a valid {', '.join(bad)})")
    if any(Path(rel).is_absolute() or ".." in Path(rel).parts for rel in meta["files"]):
        raise _Bad(f"has malformed metadata ({_META} names a file outside the checkpoint)")
    if str(meta["step"]) != path.name:
        raise _Bad(f"is corrupt (metadata says step {meta['step']!r})")
    if config is not None:
        ours, theirs = signature(config), meta["signature"]
        diffs = [
            f"{k}={theirs.get(k, '<unset>')!r}, config has {ours.get(k, '<unset>')!r}"
            for k in sorted(set(ours) | set(theirs)) if ours.get(k) != theirs.get(k)
        ]
        if diffs:
            raise _Bad("was trained with " + "; ".join(diffs), incompatible=True)


def _check_target(meta: dict, target) -> None:
    """The target's leaf paths, shapes and dtypes must equal the saved ones."""
    flat = jax.tree_util.tree_flatten_with_path(target)[0]
    want = {jax.tree_util.keystr(p): x for p, x in flat}
    have = {leaf["path"]: leaf for leaf in meta["leaves"]}
    if list(want) != list(have):
        missing, extra = [p for p in want if p not in have], [p for p in have if p not in want]
        parts = [f"lacks {', '.join(missing[:3])}"] if missing else []
        parts += [f"has extra {', '.join(extra[:3])}"] if extra else []
        detail = "; ".join(parts) or "has the same leaves in another order"
        raise _Bad(f"does not match the target state's structure (checkpoint {detail})", incompatible=True)
    for p, x in want.items():
        dtype = getattr(x, "dtype", None)
        shape, dtype = tuple(np.shape(x)), jnp.dtype(np.asarray(x).dtype if dtype is None else dtype).name
        saved = have[p]
        if tuple(saved["shape"]) != shape or saved["dtype"] != dtype:
            raise _Bad(
                f"does not match the target state: leaf {p} is {saved['dtype']}{saved['shape']} in the checkpoint, "
                f"{dtype}{list(shape)} in the target",
                incompatible=True,
            )


def _check_files(path: Path, meta: dict) -> None:
    for rel, want in meta["files"].items():
        f = path / rel
        if not f.is_file():
            raise _Bad(f"is corrupt (array file {rel} is missing)")
        size = f.stat().st_size
        if size != want["size"]:
            raise _Bad(f"is corrupt (array file {rel} is {size} bytes, {want['size']} were written)")
        if file_sha256(f) != want["sha256"]:
            raise _Bad(f"is corrupt (array file {rel} fails its checksum)")


def _read_leaves(path: Path, meta: dict) -> list[np.ndarray]:
    """All leaves of the checkpoint as numpy arrays, after every integrity check."""
    _check_files(path, meta)
    specs = [(tuple(leaf["shape"]), jnp.dtype(leaf["dtype"])) for leaf in meta["leaves"]]
    dropped = {i for i, leaf in enumerate(meta["leaves"]) if leaf.get("dropped")}  # a lean copy's (None here)
    names = {f"leaf{i}" for i, (shape, _) in enumerate(specs) if int(np.prod(shape)) and i not in dropped}
    arrays: dict = {}
    if names:
        ckptr = _checkpointer()
        try:
            restore_args = {n: ocp.RestoreArgs(restore_type=np.ndarray) for n in names}
            arrays = ckptr.restore((path / _ARRAYS).absolute(), args=ocp.args.PyTreeRestore(restore_args=restore_args))
        except Exception as e:  # orbax/tensorstore raise many types; the first line names the problem
            first = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
            raise _Bad(f"is unreadable ({type(e).__name__}: {first})") from e
        finally:
            ckptr.close()
    leaves = []
    for i, (shape, dtype) in enumerate(specs):
        path_i = meta["leaves"][i]["path"]
        if i in dropped:
            leaves.append(None)
            continue
        if f"leaf{i}" in names and f"leaf{i}" not in arrays:
            raise _Bad(f"is corrupt (the array of leaf {path_i} is missing)")
        x = np.asarray(arrays[f"leaf{i}"]) if f"leaf{i}" in names else np.zeros(shape, dtype)
        if x.shape != shape or x.dtype != dtype:
            raise _Bad(f"is corrupt (leaf {path_i} reads as {x.dtype.name}{list(x.shape)})")
        leaves.append(x)
    if _checksum([x for x in leaves if x is not None]) != meta["checksum"]:
        raise _Bad("is corrupt (checksum mismatch)")
    return leaves


def _newest_valid(run_dir, config, target, step) -> tuple[int, dict, list[np.ndarray]]:
    """The newest fully checked (step, meta, leaves), warning about each newer one skipped.

    If none passes, raise the newest one's error, with ``failures``: (step, problem) for all.
    """
    ckdir = checkpoint_dir(run_dir)
    steps = [int(step)] if step is not None else list_checkpoints(run_dir)[::-1]
    if not steps:
        raise CheckpointError(f"no checkpoints in {ckdir}")
    failures: list[tuple[int, Path, _Bad]] = []
    for s in steps:
        path = ckdir / str(s)
        try:
            meta = _read_meta(path)
            _check_meta(path, meta, config)
            if target is not None:
                _check_target(meta, target)
            leaves = _read_leaves(path, meta)
        except _Bad as e:
            failures.append((s, path, e))
            continue
        except (KeyError, TypeError, ValueError, AttributeError) as e:  # an entry of meta.json of the wrong form
            failures.append((s, path, _Bad(f"has malformed metadata ({_META}: {type(e).__name__} {e})")))
            continue
        for bad, _, e in failures:
            warnings.warn(f"checkpoint {bad} {e.problem}; falling back to {s}", CheckpointWarning, stacklevel=3)
        return s, meta, leaves
    bad, path, e = failures[0]
    others = f" (and {len(failures) - 1} older checkpoint(s) failed too)" if len(failures) > 1 else ""
    cls = IncompatibleCheckpointError if e.incompatible else CheckpointError
    err = cls(f"checkpoint {bad} at {path} {e.problem}{others}")
    err.failures = [(f_step, f.problem) for f_step, _, f in failures]
    raise err from e


def latest_valid(run_dir: str | os.PathLike, config: Config | None = None) -> int | None:
    """The newest step that passes every check (format, signature if `config`, files, checksum), or None.

    Reads every candidate's arrays. Each newer checkpoint skipped is reported with a
    `CheckpointWarning` ("checkpoint 120 is corrupt (checksum mismatch); falling back to 100").
    """
    if not list_checkpoints(run_dir):
        return None
    try:
        return _newest_valid(run_dir, config, None, None)[0]
    except CheckpointError as e:
        for bad, problem in e.failures:
            warnings.warn(f"checkpoint {bad} {problem}; no valid checkpoint left", CheckpointWarning, stacklevel=2)
        return None


def restore(run_dir: str | os.PathLike, target, config: Config, step: int | None = None, fill=None) -> tuple[Any, dict]:
    """Restore checkpoint `step` (default: the newest valid one) into the structure of `target`.

    `target` is a pytree of arrays or `jax.ShapeDtypeStruct`s (e.g. from `jax.eval_shape`);
    leaves come back as numpy arrays where the target leaf is one, else as jax arrays on the
    target leaf's sharding (default device if it has none; a sharding over several processes
    takes each process's own shards).
    fill: for a lean copy (`save_lean_copy`), the values of its dropped leaves: a state of the
    target's structure with real arrays (a fresh init), or a function returning one, called only
    for a lean copy.
    Raises `IncompatibleCheckpointError` on a signature or structure mismatch and
    `CheckpointError` when the checkpoint is missing, unreadable or corrupt, or lean and no `fill`.
    """
    s, meta, leaves = _newest_valid(run_dir, config, target, step)
    flat, treedef = jax.tree_util.tree_flatten(target)
    if any(x is None for x in leaves):
        if fill is None:
            raise CheckpointError(f"checkpoint {s} of {run_dir} is a lean copy without {', '.join(meta['lean'])}: "
                                  "it resumes a run (train, sweeps refill them), it is not a whole state")
        fresh = jax.tree_util.tree_leaves(fill() if callable(fill) else fill)
        if len(fresh) != len(flat) or any(np.shape(f) != tuple(np.shape(t)) for f, t in zip(fresh, flat)):
            raise ValueError("fill does not have the target's leaves and shapes")
    else:
        fresh = [None] * len(flat)
    out = []
    for x, t, f in zip(leaves, flat, fresh):
        if x is None and isinstance(f, jax.Array) and not isinstance(t, np.ndarray):
            out.append(f)  # a dropped leaf: the fresh state's, where it already is (e.g. on every process's devices)
            continue
        x = np.asarray(jax.device_get(f)) if x is None else x
        out.append(x if isinstance(t, np.ndarray) else _place(x, getattr(t, "sharding", None)))
    return jax.tree_util.tree_unflatten(treedef, out), meta


def _place(x: np.ndarray, sharding):
    """`x` on `sharding`; one that spans several processes' devices gets from each process only the
    shards of its own devices (every process has read the whole checkpoint)."""
    if sharding is not None and not sharding.is_fully_addressable:
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])
    return jax.device_put(x, sharding)

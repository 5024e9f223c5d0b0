#!/usr/bin/env python
"""Carry a run folder (a fig4.py/fig4_gpu.sh DIR, a sweep, a run) to another machine without its replay.

    python experiments/repro/carry.py pack SRC OUT [--name carry] [--part-mib 15]
    python experiments/repro/carry.py unpack OUT/carry.json DEST

The device machine keeps run folders only while it is held, and what a call brings back is a few files
of at most 16 MiB; a run's checkpoints are mostly its replay (100,000 rows) and its envs' states (by the
arrays' shapes at fig4_gpu.sh's 128 envs, 37 and 3 of a springwall point's 42 MiB; `pack` prints and
records the split it made, ``array_mib``). `pack` copies SRC without them: every file but the
checkpoints and the XLA compile cache (``xla-cache``), skills exports whole (networks only), and for every run folder in it one lean copy
of its newest checkpoint (`skill_mjx.checkpoint.save_lean_copy`: networks, target, optimiser, observation
statistics, hyper-parameters, RNG key and counters). For the points of a
sweep (``points/<i>``) it is the newest step all of them hold, as `sweep.resume_sweep` needs (SRC may be an
unpacked carry: its lean copies are copied as they are, so a carry can be repacked, e.g. without some folders). The copy
is one gzip tarball split into OUT/<name>.tgz.<k> parts of at most ``--part-mib`` MiB, and OUT/<name>.json
(written last) lists them with their sizes and sha256s.

`unpack` checks every part against the list and the whole against its sha256, then extracts into DEST,
which must not exist yet (nothing is overwritten), through a hidden folder beside it renamed into place
at the end. A run resumed from a lean copy (fig4.py ``--extend``, `sweep.resume_sweep`, `make pretrain
RESUME=1`) starts from an empty replay, which refills (``learning_starts``, at least one window a
env) before learning goes on, and from reset envs: the networks, optimiser and counters go on where they
were, the replay's contents are what is lost (docs/results.md says where a run went through one).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np

from skill_mjx import checkpoint, export
from skill_mjx.metrics import write_json

SKIP_DIRS = ("checkpoints", "xla-cache")  # never copied: a run's checkpoints (lean copies instead), the compile cache


def run_folders(src: Path) -> list[list[Path]]:
    """The folders under `src` that hold checkpoints, grouped: the points of one sweep together (they must
    resume from one step), every other run alone."""
    found = sorted(p.parent for p in src.rglob("checkpoints") if p.is_dir() and "xla-cache" not in p.parts)
    groups: dict[Path, list[Path]] = {}
    for d in found:
        key = d.parent.parent if d.parent.name == "points" and d.name.isdigit() else d
        groups.setdefault(key, []).append(d)
    return list(groups.values())


def _lean_group(src: Path, stage: Path, group: list[Path]) -> int | None:
    """Lean copies of one group's newest step that every folder of it holds and that copies for all;
    a skills export (`skill_mjx.export`: networks only, small) is copied whole instead (None)."""
    if all(export.is_export(d) for d in group):
        for d in group:
            shutil.copytree(d / "checkpoints", stage / d.relative_to(src) / "checkpoints")
        return None

    def copy_all(step):
        try:
            for d in group:
                checkpoint.save_lean_copy(d, stage / d.relative_to(src), step)
        except checkpoint.CheckpointError:
            for d in group:
                shutil.rmtree(stage / d.relative_to(src) / "checkpoints", ignore_errors=True)
            raise
        return step

    names = ", ".join(str(d.relative_to(src)) for d in group[:3]) + (" ..." if len(group) > 3 else "")
    return checkpoint.at_common_step(group, copy_all, f"{names}: no checkpoint step that every folder holds copies")


def _leaf_mib(leaf: dict) -> float:
    """A checkpoint leaf's array size (MiB) from its metadata's shape and dtype."""
    return math.prod(leaf["shape"]) * np.dtype(leaf["dtype"]).itemsize / 2**20


def pack(src: str | Path, out: str | Path, name: str = "carry", part_mib: float = 15.0) -> dict:
    """Pack `src` into `out` (see the module's doc); returns the manifest."""
    src, out = Path(src).resolve(), Path(out)
    if not src.is_dir():
        raise SystemExit(f"carry pack: {src} is not a folder")
    if out.resolve().is_relative_to(src):
        raise SystemExit(f"carry pack: {out} is inside {src}; give a folder outside it")
    if part_mib <= 0:
        raise SystemExit(f"carry pack: --part-mib must be positive, got {part_mib}")
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / f"{name}.json"
    with tempfile.TemporaryDirectory(dir=out, prefix=f".{name}-") as tmp:
        stage = Path(tmp) / "stage"
        shutil.copytree(src, stage, ignore=lambda d, names: [n for n in names if n in SKIP_DIRS])
        steps, mib = {}, {"kept": 0.0, "dropped": 0.0}  # the lean copies' arrays by their shapes (uncompressed)
        for group in run_folders(src):
            if (step := _lean_group(src, stage, group)) is not None:
                for d in group:
                    steps[str(d.relative_to(src))] = step
                    for leaf in checkpoint.read_meta(stage / d.relative_to(src), step)["leaves"]:
                        mib["dropped" if leaf.get("dropped") else "kept"] += _leaf_mib(leaf)
        tarball = Path(tmp) / f"{name}.tgz"
        with tarfile.open(tarball, "w:gz") as tar:
            tar.add(stage, arcname=".")
        size, part = tarball.stat().st_size, int(part_mib * 2**20)
        parts = []
        with open(tarball, "rb") as f:
            for k in range(max(1, -(-size // part))):
                p = Path(tmp) / f"{name}.tgz.{k}"
                p.write_bytes(f.read(part))
                parts.append({"file": p.name, "size": p.stat().st_size, "sha256": checkpoint.file_sha256(p)})
        manifest = {"source": str(src), "size": size, "sha256": checkpoint.file_sha256(tarball), "parts": parts,
                    "lean_steps": steps, "dropped": list(checkpoint.LEAN_DROPPED), "array_mib": mib}
        for entry in parts:  # the parts, then the manifest: its presence says the set is whole
            os.replace(Path(tmp) / entry["file"], out / entry["file"])
        write_json(manifest_path, manifest)
    return manifest


def unpack(manifest_path: str | Path, dest: str | Path) -> Path:
    """Check and extract a packed copy into `dest` (which must not exist); returns `dest`."""
    manifest_path, dest = Path(manifest_path), Path(dest)
    try:
        manifest = json.loads(manifest_path.read_text())
        parts = [(manifest_path.parent / e["file"], e) for e in manifest["parts"]]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"carry unpack: {manifest_path} is not a carry manifest ({type(e).__name__}: {e})")
    if dest.exists():
        raise SystemExit(f"carry unpack: {dest} exists already; give a new folder (nothing is overwritten)")
    for path, entry in parts:
        if not path.is_file():
            raise SystemExit(f"carry unpack: part {path} is missing")
        if path.stat().st_size != entry["size"] or checkpoint.file_sha256(path) != entry["sha256"]:
            raise SystemExit(f"carry unpack: part {path} is damaged (its size or sha256 differs from {manifest_path}'s)")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}-carry-"))
    try:
        whole = tmp / "whole.tgz"
        with open(whole, "wb") as f:
            for path, _ in parts:
                with open(path, "rb") as part:
                    shutil.copyfileobj(part, f)
        if checkpoint.file_sha256(whole) != manifest["sha256"]:
            raise SystemExit(f"carry unpack: the joined parts fail {manifest_path}'s sha256")
        with tarfile.open(whole, "r:gz") as tar:
            tar.extractall(tmp / "tree", filter="data")
        os.rename(tmp / "tree", dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dest


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("pack", help="copy SRC without its replay into parts under OUT")
    a.add_argument("src")
    a.add_argument("out")
    a.add_argument("--name", default="carry")
    a.add_argument("--part-mib", type=float, default=15.0, help="largest part (MiB; the device tool brings back <= 16)")
    b = sub.add_parser("unpack", help="check and extract a packed copy into DEST (a new folder)")
    b.add_argument("manifest")
    b.add_argument("dest")
    args = p.parse_args(argv)
    if args.cmd == "pack":
        m = pack(args.src, args.out, args.name, args.part_mib)
        print(f"packed {args.src}: {m['size'] / 2**20:.1f} MiB in {len(m['parts'])} part(s) under {args.out}; "
              f"lean checkpoints of {len(m['lean_steps'])} run folder(s) at steps {sorted(set(m['lean_steps'].values()))}, "
              f"keeping {m['array_mib']['kept']:.1f} MiB of arrays, leaving out {m['array_mib']['dropped']:.1f} MiB")
    else:
        print(f"unpacked into {unpack(args.manifest, args.dest)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

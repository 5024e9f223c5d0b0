#!/usr/bin/env python
"""Kernels and loops of a compiled program, read from its optimised HLO.

On a GPU, every instruction of a non-fused computation that is not pure
bookkeeping (parameter, tuple, get-tuple-element, bitcast, constant) is one
kernel launch or one copy: a fusion, a cuBLAS/cuDNN custom call, a copy, a
non-fused dynamic-update-slice... Every `while` is a loop whose condition the
host reads back each trip (no CUDA-graph conditional nodes by default), and
every `conditional` one more read-back. For a launch-bound program (tiny
matmuls), launches per update and loop trips per update are the cost model.

    python bench/hlo_stats.py [--task pointmass-leftright] [--envs 1024] [--batch 102] [--updates 1]
                              [--gate mask|cond] [--src OTHER/src] [--json out.json]

Prints, for the training chunk (`Learner.step`), the launches of one chunk
iteration (acting + updates) with every loop expanded by its known trip
count, and the loops inside it. Run on the GPU machine for GPU numbers (the
CPU backend fuses differently, and lowers threefry as a rolled loop, which is
counted here as one launch, as a GPU's unrolled fusion would be).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "bench"))
from profile_learner import phase_of, source_op  # noqa: E402  (the learner's phases, by its named scopes)

BOOKKEEPING = {"parameter", "tuple", "get-tuple-element", "bitcast", "constant", "after-all", "partition-id",
               "replica-id", "opt-barrier", "add-dependency"}
_COMP = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s*\(.*\)\s*->\s*.*\{\s*$")
_INST = re.compile(r"^\s*(?:ROOT\s+)?%?[\w.\-]+\s*=\s*.*?\s([a-z][\w\-]*)\((.*)$")


def parse(text: str):
    """-> (entry name, {computation: [(opcode, rest of line)]})."""
    comps, entry, cur = {}, None, None
    for line in text.splitlines():
        m = _COMP.match(line)
        if m:
            cur = m.group(2)
            comps[cur] = []
            if m.group(1):
                entry = cur
            continue
        if line.strip() == "}":
            cur = None
            continue
        if cur is not None:
            mi = _INST.match(line)
            if mi:
                comps[cur].append((mi.group(1), line))
    return entry, comps


def _called(rest: str, key: str) -> list[str]:
    m = re.search(key + r"=\{?([^},]+(?:,\s*%?[\w.\-]+)*)\}?", rest)
    return [c.strip().lstrip("%") for c in m.group(1).split(",")] if m else []


def _is_threefry(line: str) -> bool:
    """jax's threefry2x32 on CPU: a 5-trip loop whose state is one s32 counter and u32 words only."""
    m = re.search(r"=\s*\((.*?)\)\s*while\(", line)
    if not m or _trip(line) != 5:
        return False
    kinds = set(re.findall(r"\b([a-z]+\d*)\[", m.group(1)))
    return kinds <= {"s32", "u32"} and "u32" in kinds


def _trip(rest: str):
    m = re.search(r'known_trip_count[^0-9]*"?n"?\s*:\s*"?(\d+)', rest)
    return int(m.group(1)) if m else None


def _label(op: str, rest: str) -> str:
    """A launch's kind: the opcode, a fusion's kind, a custom call's target."""
    if op == "fusion":
        m = re.search(r"kind=(k\w+)", rest)
        return f"fusion:{m.group(1)}" if m else "fusion"
    if op == "custom-call":
        m = re.search(r'custom_call_target="([^"]+)"', rest)
        return f"custom-call:{m.group(1)}" if m else "custom-call"
    return op


_OP_NAME = re.compile(r'op_name="([^"]+)"')


def phase(rest: str) -> str:
    """The learner phase of an instruction (its op_name metadata; `profile_learner.PHASES`)."""
    m = _OP_NAME.search(rest)
    return phase_of(source_op(m.group(1))) if m else "no metadata"


def launches(comps, name: str, loops: list, ops: dict, depth: int = 0, weight: float = 1.0,
             phases: dict | None = None) -> float:
    """Launches of one execution of computation `name`, loops expanded (unknown trips count once);
    `ops` accumulates them by kind (`_label`), `phases` (if given) by the learner phase of each
    launching instruction (`phase`), weighted by trip counts (`weight` executions)."""
    total = 0.0
    rest = ""

    def count(label, w=weight):
        ops[label] = ops.get(label, 0.0) + w
        if phases is not None:
            ph = phase(rest)
            phases[ph] = phases.get(ph, 0.0) + w

    for op, rest in comps.get(name, []):
        if op in BOOKKEEPING:
            continue
        if op == "while" and _is_threefry(rest):  # the CPU backend lowers threefry as a rolled loop; GPUs fuse it
            total += 1
            count("threefry")
        elif op == "while":
            body, cond = _called(rest, "body")[0], _called(rest, "condition")[0]
            n = _trip(rest)
            inner = weight * (n or 1)
            per = (launches(comps, body, loops, ops, depth + 1, inner, phases)
                   + launches(comps, cond, loops, ops, depth + 1, inner, phases) + 1)  # +1: the read-back
            count("while read-back", inner)
            loops.append({"depth": depth, "trip_count": n, "launches_per_trip": per})
            total += per * (n or 1)
        elif op == "conditional":
            branches = _called(rest, "branch_computations") or _called(rest, "true_computation") + _called(rest, "false_computation")
            walked = []  # (launches, kinds, phases) of each branch; the dearest one is counted
            for b in branches:
                kinds: dict = {}
                by_phase: dict | None = None if phases is None else {}
                walked.append((launches(comps, b, loops, kinds, depth + 1, weight, by_phase), kinds, by_phase))
            cost, kinds, by_phase = max(walked, key=lambda w: w[0], default=(0.0, {}, {}))
            total += 1 + cost
            count("conditional")
            for k, v in kinds.items():
                ops[k] = ops.get(k, 0.0) + v
            for k, v in (by_phase or {}).items():
                phases[k] = phases.get(k, 0.0) + v
            loops.append({"depth": depth, "conditional": len(branches), "launches": cost})
        elif op == "call":
            total += sum(launches(comps, c, loops, ops, depth, weight, phases) for c in _called(rest, "to_apply"))
        else:
            total += 1
            count(_label(op, rest))
    return total


def chunk_stats(text: str) -> dict:
    entry, comps = parse(text)
    loops: list = []
    ops: dict = {}
    phases: dict = {}
    total = launches(comps, entry, loops, ops, phases=phases)
    outer = [lp for lp in loops if lp.get("depth") == 0 and "trip_count" in lp]
    main = max(outer, key=lambda lp: (lp["trip_count"] or 0) * lp["launches_per_trip"]) if outer else None
    inner = [lp for lp in loops if lp.get("depth", 0) >= 1]
    return {
        "launches_per_chunk": total,
        "chunk_iterations": main["trip_count"] if main else None,
        "launches_per_iteration": main["launches_per_trip"] if main else None,
        "while_loops": sum("trip_count" in lp for lp in loops),
        "conditionals": sum("conditional" in lp for lp in loops),
        # launches of one execution of each conditional's dearest branch (the learner's update block)
        "conditional_launches": [round(lp["launches"]) for lp in loops if "conditional" in lp],
        "launches_by_kind_per_chunk": dict(sorted(((k, round(v)) for k, v in ops.items()), key=lambda kv: -kv[1])),
        # by the learner's named scopes (act, act/env, act/insert, learn, learn/sample; other)
        "launches_by_phase_per_chunk": dict(sorted(((k, round(v)) for k, v in phases.items()), key=lambda kv: -kv[1])),
        "inner_loops": sorted(((lp.get("trip_count"), round(lp.get("launches_per_trip", 0))) for lp in inner if "trip_count" in lp),
                              key=lambda x: -(x[0] or 1) * x[1]),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="pointmass-leftright", help="a registered task, or 'null' (bench.py's free env: the learner alone)")
    p.add_argument("--envs", type=int, default=1024)
    p.add_argument("--batch", type=int, default=102)
    p.add_argument("--updates", type=int, default=1)
    p.add_argument("--chunk-iters", type=int, default=10)
    p.add_argument("--gate", choices=("mask", "cond"), help="the learner's warm-up gate (default: the learner's default)")
    p.add_argument("--src", help="another source tree's src/ to import skill_mjx from (e.g. a `git worktree` of an older commit)")
    p.add_argument("--json")
    a = p.parse_args(argv)
    if a.src:
        sys.path.insert(0, str(Path(a.src).resolve()))
    import jax

    from skill_mjx import envs
    from skill_mjx.config import Config
    from skill_mjx.learner import hparams_from, make_train_step

    cfg = Config(task="pointmass-leftright" if a.task == "null" else a.task, num_envs=a.envs, batch_size=a.batch, updates_per_iter=a.updates, chunk_iters=a.chunk_iters,
                 replay_capacity=a.envs * 64)
    if a.task == "null":
        from bench import null_env

        env = null_env()
    else:
        env = envs.make(a.task)
    learner = make_train_step(cfg, env, **({"gate": a.gate} if a.gate else {}))
    ts = jax.eval_shape(lambda: learner.init(jax.random.PRNGKey(0), hparams_from(cfg)))
    text = learner.step.lower(ts).compile().as_text()
    stats = {"backend": jax.default_backend(), "task": a.task, "envs": a.envs, "batch": a.batch, "updates_per_iter": a.updates,
             "gate": a.gate or "default", "src": a.src or "this tree", **chunk_stats(text)}
    print(json.dumps(stats, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(stats, indent=1))
    return stats


if __name__ == "__main__":
    main()

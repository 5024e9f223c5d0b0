"""bench/hlo_stats.py reads loops and launches from compiled HLO (the profile of docs/benchmarks.md);
bench/env_speed.py merges earlier runs' rows into one table; bench/bench.py plans, renders and (scaling) runs."""

import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from skill_mjx import envs

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import hlo_stats  # noqa: E402
import env_speed  # noqa: E402
import profile_learner  # noqa: E402


def test_env_speed_merge_keeps_earlier_rows_and_replaces_remeasured_ones():
    prior = [{"family": "a", "envs": 1, "v": "old"}, {"family": "b", "envs": 1, "v": "old"}]
    new = [{"family": "b", "envs": 1, "v": "new"}, {"family": "b", "envs": 4, "v": "new"}]
    merged = env_speed.merge(prior, new, env_speed._key)
    assert [(r["family"], r["envs"], r["v"]) for r in merged] == [("a", 1, "old"), ("b", 1, "new"), ("b", 4, "new")]


def _text(f, *args):
    return jax.jit(f).lower(*args).compile().as_text()


def test_loop_found_with_its_trip_count_and_launches_expanded():
    def f(x, y):
        body = lambda i, c: jnp.sin(c @ y) * 2.0 + i  # noqa: E731  (a dot: not fusible into one kernel with the rest)
        return jax.lax.fori_loop(0, 7, body, x)

    x = jnp.ones((8, 8))
    stats = hlo_stats.chunk_stats(_text(f, x, x))
    assert stats["while_loops"] == 1 and stats["chunk_iterations"] == 7
    per_trip = stats["launches_per_iteration"]
    assert per_trip >= 2  # at least the dot and the read-back of the loop condition
    assert stats["launches_per_chunk"] >= 7 * per_trip
    by_kind = stats["launches_by_kind_per_chunk"]  # the same launches, by kind, loops expanded
    assert abs(sum(by_kind.values()) - stats["launches_per_chunk"]) <= len(by_kind)  # per-kind rounding
    assert by_kind["while read-back"] == 7


def test_launches_by_phase_follow_the_named_scopes():
    """hlo_stats splits the same launches by the learner phase of each launching instruction's
    op_name (named scopes), loops expanded: the scoped dot runs 7 times in the learn phase."""
    def chunk(x, y):  # named as the learner's program, whose jit(chunk)/ scope every op shares
        def body(i, c):
            with jax.named_scope("learn"):
                c = jnp.sin(c @ y)
            with jax.named_scope("act"):
                return c * 2.0 + i

        return jax.lax.fori_loop(0, 7, body, x)

    x = jnp.ones((8, 8))
    stats = hlo_stats.chunk_stats(_text(chunk, x, x))
    phases = stats["launches_by_phase_per_chunk"]
    assert abs(sum(phases.values()) - stats["launches_per_chunk"]) <= len(phases)  # every launch has a phase
    assert phases["learn"] >= 7 and set(phases) <= {"learn", "act", "other", "no metadata"}


def test_threefry_loops_are_not_counted_as_loops():
    """The CPU backend lowers threefry as a 5-trip loop; a GPU fuses it, so it counts as one launch."""
    def g(key):
        return jax.random.normal(key, (16,)).sum()

    text = _text(g, jax.random.PRNGKey(0))
    if jax.default_backend() == "cpu":
        assert " while(" in text  # the rolled threefry loop is there to be recognised
    stats = hlo_stats.chunk_stats(text)
    assert stats["while_loops"] == 0 and stats["launches_per_chunk"] >= 1


def test_trace_summary_and_kernel_sources_from_known_intervals():
    """Busy time is the union of kernel intervals (overlaps counted once), gaps are measured
    between consecutive kernels, and a kernel is named after its HLO instruction's source op."""
    kernels = [("input_reduce_fusion_9", 0.0, 10_000.0), ("gemm", 5_000.0, 12_000.0), ("input_reduce_fusion_9", 20_000.0, 30_000.0)]
    hlo = ('  %input_reduce_fusion.9 = f32[4]{0} fusion(%p), kind=kInput, calls=%fc, '
           'metadata={op_name="jit(chunk)/while/body/closed_call/cond/branch_1_fun/transpose(jvp(Policy))/reduce_sum" stack_frame_id=3}\n'
           '  %wrapped-add.2 = s32[] fusion(%a), kind=kLoop, metadata={op_name="jit(chunk)/while/body/add"}\n')
    src = profile_learner.kernel_sources(hlo)
    assert src == {"input_reduce_fusion_9": "transpose(jvp(Policy))/reduce_sum", "wrapped_add_2": "add"}
    s = profile_learner.summarise(kernels, updates=2, sources=src)
    assert s["kernels_per_update"] == 1.5
    assert s["span_us_per_update"] == 15.0  # 0 .. 30 µs over 2 updates
    assert s["busy_us_per_update"] == 11.0  # [0, 12) + [20, 30) = 22 µs
    assert abs(s["busy_frac"] - 22 / 30) < 1e-12
    assert s["gap_us_median"] == 4.0  # gaps 0 (overlap) and 8 µs
    top = s["top"][0]
    assert top["name"] == "input_reduce_fusion_9" and top["count_per_update"] == 1.0
    assert top["source"] == "transpose(jvp(Policy))/reduce_sum" and s["top"][1]["source"] is None


def test_trace_phases_follow_the_learners_named_scopes():
    """A kernel's phase is the finest of the learner's scopes its source op starts with (library
    kernels: unattributed; ops outside the scopes: other), and the learner's chunk carries those
    scopes (its lowered program, traced on the pure-JAX twin: no compile)."""
    import fast_pointmass

    from skill_mjx.learner import hparams_from, make_train_step

    src = {"k_env": "act/env/vmap()/Wrapped.step/add", "k_ins": "act/insert/dynamic_update_slice",
           "k_pol": "act/Policy/Dense_0/dot_general", "k_smp": "learn/sample/gather",
           "k_grad": "learn/transpose(jvp(Q))/dot_general", "k_loop": "add", "k_actor": "actor/x"}
    assert {k: profile_learner.phase_of(v) for k, v in src.items()} == {
        "k_env": "act/env", "k_ins": "act/insert", "k_pol": "act", "k_smp": "learn/sample",
        "k_grad": "learn", "k_loop": "other", "k_actor": "other"}  # "actor/..." is not the scope "act"
    assert profile_learner.phase_of(None) == "unattributed"
    gpu = {  # op names of session 33's H200 trace (jax 0.11.2): inlined calls named eval_jaxpr
        "eval_jaxpr/act/env/vmap()/eval_jaxpr/jit(step)/step/forward/solve/while": "act/env",
        "eval_jaxpr/act/reduce_sum": "act",
        "eval_jaxpr/learn/transpose(jvp(Policy))/MLP_0/Dense_0/reduce_sum": "learn"}
    assert {k: profile_learner.phase_of(profile_learner.source_op(k)) for k in gpu} == gpu
    kernels = [("k_env", 0.0, 4_000.0), ("k_env", 2_000.0, 6_000.0), ("k_grad", 6_000.0, 7_000.0), ("gemm", 7_000.0, 8_000.0)]
    s = profile_learner.summarise(kernels, updates=2, sources=src, iterations=2)
    assert s["span_us_per_iter"] == 4.0 and s["busy_us_per_iter"] == 4.0
    assert s["phases"] == {"act/env": {"kernels_per_iter": 1.0, "busy_us_per_iter": 3.0},
                           "learn": {"kernels_per_iter": 0.5, "busy_us_per_iter": 0.5},
                           "unattributed": {"kernels_per_iter": 0.5, "busy_us_per_iter": 0.5}}
    from helpers import tiny_config

    env = envs.make(fast_pointmass.NAME)
    cfg = tiny_config(task=fast_pointmass.NAME, num_envs=2, batch_size=2, chunk_iters=2)
    learner = make_train_step(cfg, env)
    text = learner.step.lower(learner.init(jax.random.PRNGKey(0), hparams_from(cfg))).as_text(debug_info=True)
    found = {profile_learner.phase_of(profile_learner.source_op(n)) for n in re.findall(r'loc\("([^"]+)"', text)}
    assert set(profile_learner.PHASES) <= found, found  # the op names the compiled program's metadata carries


def test_every_benchmark_table_row_has_its_headers_cell_count():
    """bench.render_markdown on the committed results plus a failed job of every kind: each table's
    rows, error rows included, have as many cells as its header (a short row shifts the columns)."""
    import json

    import bench

    data = json.loads((Path(__file__).resolve().parents[1] / "docs" / "benchmarks.json").read_text())
    data["records"] += [
        dict(kind="brax", task="pointmass-leftright", envs=64, batch_transitions=100, grad_updates_per_step=2, rr=3.1, error="boom"),
        dict(kind="learner", batch=256, seq_len=10, error="out of memory"),
        dict(kind="learner", batch=512, seq_len=10, skipped="no time left", compute_dtype="bfloat16"),
        dict(kind="learner", batch=256, seq_len=10, q_critics=2, updates_per_s=2000.0, sampled_transitions_per_s=5.12e6,
             compile_s=12.0, peak_bytes=2**30),
        dict(kind="ablation", what="gate", variant="mask", task="pointmass-4goal", envs=4, error="bad"),
        dict(kind="solve", method="ours", envs=16, error="diverged"),
        dict(kind="xla", of="raw", what="xla_flags", variant="default", xla_flags="", task="pointmass-leftright", envs=64,
             wrapped_env_steps_per_s=1e6),
        dict(kind="xla", of="train", what="xla_flags", variant="default", xla_flags="", task="pointmass-leftright", envs=64,
             rr_target=1, rr=1.0, batch=6, env_steps_per_s=4e5, updates_per_s=400.0, compile_s=9.0),
        dict(kind="xla", of="raw", what="xla_flags", variant="while+conditional", task="pointmass-leftright", envs=64,
             xla_flags="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL", error="INTERNAL: graph"),
        *(dict(kind="scaling", task="railpush-pretrain", envs_per_device=1024, devices=d, envs=1024 * d, batch=102 * d,
               seq_len=10, updates_per_iter=1, rr_target=1, rr=0.996, env_steps_per_s=sps, updates_per_s=sps / 1024,
               sampled_transitions_per_s=sps * 0.996, compile_s=20.0, peak_bytes=2**29)
          for d, sps in ((2, 1.6e5), (1, 1e5))),
        dict(kind="scaling", task="railpush-pretrain", envs_per_device=1024, devices=4, envs=4096, batch=408, seq_len=10,
             updates_per_iter=1, rr_target=1, rr=0.996, error="INTERNAL: NCCL"),
        dict(kind="scaling", task="railpush-pretrain", envs_per_device=1024, skipped="devices [8] asked for, 4 visible"),
    ]
    tables, rows = {}, []
    for line in bench.render_markdown(data).splitlines() + [""]:
        if line.startswith("|"):
            rows.append(line)
        elif rows:
            tables[rows[0]] = rows
            rows = []
    cells = lambda row: row.count("|") - 1  # noqa: E731  (no cell of these tables holds a '|')
    assert len(tables) == 7  # training speed, Brax details, learner, ablations, XLA settings, scaling, time to solve
    for header, body in tables.items():
        assert set(body[1].strip("|").split("|")) == {"---"}, header
        assert [cells(r) for r in body] == [cells(header)] * len(body), header
    assert any("| out of memory |" in r for t in tables.values() for r in t)
    assert any("| error: diverged |" in r for t in tables.values() for r in t)
    xla = next(t for h, t in tables.items() if "XLA_FLAGS" in h)
    assert any("| default | — | pointmass-leftright | 64 | 1 M | 400 k | 0.40 |" in r for r in xla), xla
    assert any(r.startswith("| while+conditional |") and "INTERNAL: graph" in r for r in xla), xla
    scaling = next(t for h, t in tables.items() if "envs per device" in h)
    # in device order, each against the 1-device row: 160 k / (2 x 100 k) = 0.80
    assert [r.split("|")[4].strip() for r in scaling[2:]] == ["1", "2", "4", "—"], scaling
    assert "| 2 | 2048 | 160 k | 156 | 159 k | 0.80 |" in scaling[3] and "| 1.00 |" in scaling[2], scaling
    assert "INTERNAL: NCCL" in scaling[4] and "4 visible" in scaling[5], scaling
    learner = next(t for h, t in tables.items() if "hidden layers" in h)
    assert any(r.startswith("| 256×10 | float32, 2 critics | 2 k | 5.12 M |") for r in learner), learner
    # a critics variant is a record of its own: merged runs keep it apart from the one-critic row
    one, two = (bench.record_key(dict(kind="learner", batch=256, seq_len=10, **kw)) for kw in ({}, {"q_critics": 2}))
    assert one != two and two.endswith("critics2")


def test_bench_plan_follows_families_sections_and_inline(monkeypatch, tmp_path):
    """The point-mass ablation runs only with the point mass among --families (session 33 ran it for a
    railpush-only call); --sections xla plans one job per XLA setting, whose flags run_job puts into
    the worker's XLA_FLAGS after the caller's; --inline cannot set them, so plans none and says so."""
    import subprocess

    import bench

    ids = lambda argv: [j["id"] for j in bench.plan(bench.parse_args(argv), set(), None)[0]]  # noqa: E731
    assert not any(i.startswith("ablation") for i in ids(["--families", "railpush", "--sizes", "16384"]))
    jobs, notes = bench.plan(bench.parse_args(["--families", "railpush", "--sections", "ablation,train", "--sizes", "1024"]), set(), None)
    assert [j["id"] for j in jobs] == ["ours:railpush-pretrain:1024:train:rr=1,32"]
    assert any(n["job"] == "ablation" for n in notes)
    assert ids(["--sections", "ablation", "--sizes", "512"]) == ["ablation:pointmass-leftright:512"]
    jobs, _ = bench.plan(bench.parse_args(["--sections", "xla", "--sizes", "256"]), set(), None)
    assert [(j["variant"], j["envs"], j["rrs"]) for j in jobs] == [(v, 256, [1]) for v, _ in bench.XLA_VARIANTS]
    assert "xla" not in bench.parse_args([]).sections  # opt-in: not part of `make bench`
    jobs, notes = bench.plan(bench.parse_args(["--sections", "xla", "--inline"]), set(), None)
    assert jobs == [] and any(n["job"] == "xla" for n in notes)

    # scaling (opt-in): one job per family and env count per device, the device counts left to the worker
    assert "scaling" not in bench.parse_args([]).sections
    jobs, _ = bench.plan(bench.parse_args(["--sections", "scaling", "--families", "pointmass,railpush", "--sizes", "4096"]), set(), None)
    assert [(j["id"], j["devices"]) for j in jobs] == [("scaling:pointmass-leftright:4096:rr=1,32", None),
                                                       ("scaling:railpush-pretrain:4096:rr=1,32", None)]
    jobs, _ = bench.plan(bench.parse_args(["--sections", "scaling", "--families", "railpush", "--sizes", "64", "--rr", "1",
                                           "--devices", "1,2"]), set(), None)
    assert [(j["id"], j["devices"], j["rrs"]) for j in jobs] == [("scaling:railpush-pretrain:64:rr=1:d=1,2", [1, 2], [1])]
    assert bench.device_counts(1) == [1] and bench.device_counts(8) == [1, 2, 4, 8] and bench.device_counts(6) == [1, 2, 4, 6]
    assert bench.device_counts(4, [1, 2, 8]) == [1, 2]

    seen = {}

    class FakeProc:
        def __init__(self, cmd, env, **kw):
            seen["env"] = env

        def wait(self, timeout=None):
            return 0

    monkeypatch.setattr(subprocess, "Popen", FakeProc)
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/d")
    job = bench.plan(bench.parse_args(["--sections", "xla"]), set(), None)[0][2]  # while+conditional
    bench.run_job(job, 10.0, tmp_path / "bench.log", inline=False)
    assert seen["env"]["XLA_FLAGS"] == "--xla_dump_to=/tmp/d --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"


def test_bench_scaling_trains_on_each_device_count(tmp_path):
    """`bench.py --sections scaling` on 2 forced host devices (the point mass's twin, tiny): a row for 1 and
    for 2 devices, each trained through train.build_learner, with the totals doubled at 2, the same updates
    per iteration (one synchronous update of both shards) and the efficiency against the 1-device row."""
    import json
    import os
    import subprocess

    import bench
    import fast_pointmass

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, **fast_pointmass.ENV, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    cmd = [sys.executable, str(root / "bench" / "bench.py"), "--quick", "--sections", "scaling", "--families",
           fast_pointmass.NAME, "--sizes", "8", "--rr", "1", "--no-brax", "--measure-s", "0.5", "--chunk-iters", "10",
           "--out", str(tmp_path)]
    res = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    data = json.loads((tmp_path / "benchmarks.json").read_text())
    assert data["device"]["device_count"] == 2
    rows = {r["devices"]: r for r in data["records"] if r.get("kind") == "scaling"}
    assert sorted(rows) == [1, 2] and not any(r.get("error") for r in rows.values()), rows
    one, two = rows[1], rows[2]
    assert (one["envs"], one["batch"], two["envs"], two["batch"]) == (8, 1, 16, 2)
    for r in (one, two):  # every measured iteration learned, with its one update
        assert r["env_steps_per_s"] > 0 and r["skipped_updates"] == 0
        assert r["updates_per_s"] * r["envs"] == pytest.approx(r["env_steps_per_s"], rel=1e-6)
    (_, e1), (_, e2) = bench.scaling_rows(data)
    assert e1 == 1.0 and e2 == pytest.approx(two["env_steps_per_s"] / (2 * one["env_steps_per_s"]))
    assert "## Scaling over devices" in (tmp_path / "benchmarks.md").read_text()

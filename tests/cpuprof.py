"""pytest plugin: CPU-seconds per test (`make test-profile`), to see what the CI suite spends.

On 2 cores with two workers the cold suite is CPU-bound, so its wall clock is about its
CPU-seconds over 2: a test's cost is its CPU, not its wall time (which waits on the other
worker and on compile threads). Each test's figure is the CPU its worker process and the
processes it started (the CLI runs) used from the start of its setup to the end of its
teardown; threads a test file starts (the arm fixture's compile pool) count in whichever of
its tests runs meanwhile. Per file and the 15 largest tests are printed at the end, and the
XLA compiles in the test processes (jax.monitoring's backend-compile events, cache hits
included; not those of started processes): per program name, how often and how long, how many
were persistent-cache hits and how many distinct programs (cache keys, from the cache's debug
log) they were; each large test's compile seconds; and every compile over 5 s with its key and
test, to see which tests compile the same program. (The arm fixture compiles in threads, so its
compiles' keys may be mismatched or missing.) Last, the compile cache's entries that no test process
looked up: programs only started processes compiled, by the tests running when they were written.
With CPUPROF_JSON=path every test's row (CPU, wall, its compiles) is also written there as JSON.

    PYTHONPATH=tests python -m pytest tests -p cpuprof [-n 2 --dist loadfile]
"""

from __future__ import annotations

import collections
import json
import logging
import os
import resource
import time

import pytest

_ROWS: list[dict] = []
# (program name, seconds, persistent-cache key or "", hit) of this process's backend compiles
_COMPILES: list[tuple[str, float, str, bool]] = []
_LOOKUP: list[tuple[str, bool]] = []  # the cache lookup of the compile now running (key, hit)
_KEYS: set[str] = set()  # every cache key this process (or, on the controller, any worker) looked up


def _on_event(event: str, secs: float, **kw) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        key, hit = _LOOKUP.pop() if _LOOKUP else ("", False)
        _LOOKUP.clear()
        _COMPILES.append((str(kw.get("fun_name", "?")), secs, key, hit))


class _CacheLog(logging.Handler):
    """The persistent compilation cache's hit and miss lines (jax._src.compiler, DEBUG): which
    compiles are the same program (one key) in several tests."""

    def emit(self, record):
        msg = str(record.msg)
        if msg.startswith(("Persistent compilation cache hit", "PERSISTENT COMPILATION CACHE MISS")) and len(record.args) == 2:
            _LOOKUP.append((str(record.args[1]), msg.startswith("Persistent")))
            _KEYS.add(str(record.args[1]))


def pytest_configure(config):
    import jax.monitoring  # the listener before any test compiles

    jax.monitoring.register_event_duration_secs_listener(_on_event)
    log = logging.getLogger("jax._src.compiler")
    log.addHandler(_CacheLog(logging.DEBUG))
    log.setLevel(logging.DEBUG)


def _cpu() -> tuple[float, float]:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    (s0, c0), w0, n0, t0 = _cpu(), time.perf_counter(), len(_COMPILES), time.time()
    yield
    (s1, c1), w1 = _cpu(), time.perf_counter()
    _ROWS.append({"test": item.nodeid, "cpu": s1 - s0 + c1 - c0, "children": c1 - c0, "wall": w1 - w0,
                  "compiles": _COMPILES[n0:], "span": (t0, time.time())})


def pytest_sessionfinish(session):
    if hasattr(session.config, "workeroutput"):  # a pytest-xdist worker: hand the rows to the controller
        session.config.workeroutput["cpuprof"] = list(_ROWS)
        session.config.workeroutput["cpuprof_keys"] = sorted(_KEYS)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # pytest-xdist controller: a worker's rows
    _ROWS.extend(getattr(node, "workeroutput", {}).get("cpuprof", []))
    _KEYS.update(getattr(node, "workeroutput", {}).get("cpuprof_keys", []))


def pytest_terminal_summary(terminalreporter):
    if hasattr(terminalreporter.config, "workeroutput") or not _ROWS:
        return
    tr = terminalreporter
    total = sum(r["cpu"] for r in _ROWS)
    if os.environ.get("CPUPROF_JSON"):
        with open(os.environ["CPUPROF_JSON"], "w") as f:
            json.dump(_ROWS, f)
    tr.write_sep("=", f"CPU-seconds: {total:,.0f} in {len(_ROWS)} tests (setup + call + teardown, started processes included)")
    per_file = collections.Counter()
    for r in _ROWS:
        per_file[r["test"].split("::")[0]] += r["cpu"]
    for name, cpu in per_file.most_common():
        tr.write_line(f"{cpu:8.1f}  {100 * cpu / total:4.1f}%  {name}")
    tr.write_sep("-", "largest tests (CPU-s, of which in started processes; wall s; XLA compile s in the test process)")
    for r in sorted(_ROWS, key=lambda r: -r["cpu"])[:15]:
        comp = sum(c[1] for c in r["compiles"])
        tr.write_line(f"{r['cpu']:8.1f} {r['children']:7.1f} {r['wall']:7.1f} {comp:7.1f}  {r['test']}")
    by_name: dict[str, list[tuple]] = collections.defaultdict(list)
    for r in _ROWS:
        for name, secs, key, hit in r["compiles"]:
            by_name[name].append((secs, key, hit, r["test"]))
    spent = sum(c[0] for v in by_name.values() for c in v)
    tr.write_sep("-", f"XLA compiles in the test processes: {spent:,.0f} s wall in {sum(map(len, by_name.values()))} "
                      "(name: seconds; count, of them over 1 s, persistent-cache hits, distinct programs; "
                      "the 20 costliest names)")
    for name, v in sorted(by_name.items(), key=lambda kv: -sum(c[0] for c in kv[1]))[:20]:
        tr.write_line(f"{sum(c[0] for c in v):8.1f}  {len(v):4d} {sum(c[0] > 1 for c in v):4d} {sum(c[2] for c in v):4d} "
                      f"{len({c[1] for c in v if c[1]}):4d}  {name}")
    tr.write_sep("-", "compiles over 5 s (seconds, program, key, hit, test)")
    for name, v in sorted(by_name.items(), key=lambda kv: -sum(c[0] for c in kv[1])):
        for secs, key, hit, test in sorted(v, key=lambda c: c[1]):
            if secs > 5:
                tr.write_line(f"{secs:7.1f}  {name:16s} {key[-10:]:10s} {'hit ' if hit else 'miss'}  {test}")
    _small_compiles(tr)
    _children_programs(tr)


def _small_compiles(tr) -> None:
    """Where the compiles under 1 s come from (mostly tests' and the package's eager jax calls):
    the tests with the most of them, and each one's commonest program names."""
    rows = [(r["test"], [c for c in r["compiles"] if c[1] <= 1]) for r in _ROWS]
    rows = sorted(((t, v) for t, v in rows if v), key=lambda tv: -sum(c[1] for c in tv[1]))
    tr.write_sep("-", f"compiles under 1 s: {sum(c[1] for _, v in rows for c in v):,.0f} s in "
                      f"{sum(len(v) for _, v in rows)} (seconds, count, misses, test: commonest names; the 12 largest)")
    for test, v in rows[:12]:
        names = collections.Counter(c[0] for c in v)
        tr.write_line(f"{sum(c[1] for c in v):7.1f} {len(v):4d} {sum(not c[3] for c in v):4d}  {test}: "
                      + ", ".join(f"{n} x{k}" for n, k in names.most_common(4)))


def _children_programs(tr) -> None:
    """The persistent cache's entries written during this run that no test process compiled or
    read: programs compiled only in started processes (the CLI runs), each put with the tests that
    had started processes running when the entry was written (its mtime)."""
    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if not folder or not os.path.isdir(folder):
        return
    start = min(r["span"][0] for r in _ROWS)
    by_test: dict[str, list[tuple[str, int]]] = collections.defaultdict(list)
    for entry in os.scandir(folder):
        key, info = entry.name.removesuffix("-cache"), entry.stat()
        if not entry.name.endswith("-cache") or key in _KEYS or info.st_mtime < start:  # a warm cache's older entries
            continue
        tests = [r["test"] for r in _ROWS if r["children"] > 0 and r["span"][0] <= info.st_mtime <= r["span"][1]]
        by_test[" | ".join(tests) or "(no test with started processes then)"].append((key.rsplit("-", 1)[0], info.st_size))
    tr.write_sep("-", "programs compiled only in started processes (cache entries no test process used, "
                      f"by when they were written: count, MB, names): {sum(map(len, by_test.values()))}")
    for test, v in sorted(by_test.items(), key=lambda kv: -len(kv[1])):
        names = collections.Counter(n for n, _ in v)
        tr.write_line(f"{len(v):4d} {sum(b for _, b in v) / 1e6:6.1f}  {test}: "
                      + ", ".join(f"{n} x{c}" if c > 1 else n for n, c in names.most_common()))

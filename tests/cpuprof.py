"""pytest plugin: CPU-seconds per test (`make test-profile`), to see what the CI suite spends.

On 2 cores with two workers the cold suite is CPU-bound, so its wall clock is about its
CPU-seconds over 2: a test's cost is its CPU, not its wall time (which waits on the other
worker and on compile threads). Each test's figure is the CPU its worker process and the
processes it started (the CLI runs) used from the start of its setup to the end of its
teardown; threads a test file starts (the arm fixture's compile pool) count in whichever of
its tests runs meanwhile. Per file and the 15 largest tests are printed at the end, and the
XLA compiles in the test processes (jax.monitoring's backend-compile events, cache hits
included; not those of started processes): per program name, how often and how long, and each
large test's compile seconds.

    PYTHONPATH=tests python -m pytest tests -p cpuprof [-n 2 --dist loadfile]
"""

from __future__ import annotations

import collections
import resource
import time

import pytest

_ROWS: list[dict] = []
_COMPILES: list[tuple[str, float]] = []  # (program name, seconds) of this process's backend compiles


def _on_event(event: str, secs: float, **kw) -> None:
    if event == "/jax/core/compile/backend_compile_duration":
        _COMPILES.append((str(kw.get("fun_name", "?")), secs))


def pytest_configure(config):
    import jax.monitoring  # the listener before any test compiles

    jax.monitoring.register_event_duration_secs_listener(_on_event)


def _cpu() -> tuple[float, float]:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    (s0, c0), w0, n0 = _cpu(), time.perf_counter(), len(_COMPILES)
    yield
    (s1, c1), w1 = _cpu(), time.perf_counter()
    _ROWS.append({"test": item.nodeid, "cpu": s1 - s0 + c1 - c0, "children": c1 - c0, "wall": w1 - w0,
                  "compiles": _COMPILES[n0:]})


def pytest_sessionfinish(session):
    if hasattr(session.config, "workeroutput"):  # a pytest-xdist worker: hand the rows to the controller
        session.config.workeroutput["cpuprof"] = list(_ROWS)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # pytest-xdist controller: a worker's rows
    _ROWS.extend(getattr(node, "workeroutput", {}).get("cpuprof", []))


def pytest_terminal_summary(terminalreporter):
    if hasattr(terminalreporter.config, "workeroutput") or not _ROWS:
        return
    tr = terminalreporter
    total = sum(r["cpu"] for r in _ROWS)
    tr.write_sep("=", f"CPU-seconds: {total:,.0f} in {len(_ROWS)} tests (setup + call + teardown, started processes included)")
    per_file = collections.Counter()
    for r in _ROWS:
        per_file[r["test"].split("::")[0]] += r["cpu"]
    for name, cpu in per_file.most_common():
        tr.write_line(f"{cpu:8.1f}  {100 * cpu / total:4.1f}%  {name}")
    tr.write_sep("-", "largest tests (CPU-s, of which in started processes; wall s; XLA compile s in the test process)")
    for r in sorted(_ROWS, key=lambda r: -r["cpu"])[:15]:
        comp = sum(s for _, s in r["compiles"])
        tr.write_line(f"{r['cpu']:8.1f} {r['children']:7.1f} {r['wall']:7.1f} {comp:7.1f}  {r['test']}")
    by_name: dict[str, list[float]] = collections.defaultdict(list)
    for r in _ROWS:
        for name, secs in r["compiles"]:
            by_name[name].append(secs)
    spent = sum(sum(v) for v in by_name.values())
    tr.write_sep("-", f"XLA compiles in the test processes: {spent:,.0f} s wall in {sum(map(len, by_name.values()))} "
                      "(name: count, of them over 1 s, seconds; the 20 costliest names)")
    for name, v in sorted(by_name.items(), key=lambda kv: -sum(kv[1]))[:20]:
        tr.write_line(f"{sum(v):8.1f}  {len(v):4d} {sum(s > 1 for s in v):4d}  {name}")

"""Helpers shared by the test files."""

from __future__ import annotations

import contextlib
import io
import subprocess

from skill_mjx import cli


def in_process_cli(*argv: str) -> tuple[int, str, str]:
    """`cli.main(argv)` with stdout/stderr captured; an exception escaping main fails the test."""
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

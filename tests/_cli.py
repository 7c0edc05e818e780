"""Invoking the CLI in-process for tests: typer's runner, bounded so that a hang fails instead of stalling.

:func:`no_hang` is not a timing: its bound is far above any answer, so only a hang (a
refusal that comes only after the work, or never) reaches it.
"""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager

from typer.testing import CliRunner, Result

from puncture_rt.cli.main import app

runner = CliRunner()
#: seconds after which one CLI invocation counts as a hang
HANG_S = 120


@contextmanager
def no_hang(seconds: int = HANG_S) -> Iterator[None]:
    """Fail (a TimeoutError) instead of hanging the suite when the block runs longer than ``seconds``."""
    def _alarm(_sig: int, _frame: object) -> None:
        raise TimeoutError(f"no answer within {seconds} s: a hang")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def invoke(args: list[str], seconds: int = HANG_S) -> Result:
    """``puncture-rt <args>`` in-process (its result), failing after ``seconds`` rather than hanging."""
    with no_hang(seconds):
        return runner.invoke(app, args)

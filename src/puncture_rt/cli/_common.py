"""Shared CLI plumbing: error mapping, JSON printing, progress bars."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from puncture_rt.errors import PunctureError

err_console = Console(stderr=True, highlight=False)
#: results on stdout; markup off so that data (paths, event details, "[...]") prints as is
out_console = Console(highlight=False, markup=False)


@contextmanager
def handled() -> Iterator[None]:
    """Map a PunctureError to one line on stderr and its exit code (no traceback)."""
    try:
        yield
    except PunctureError as exc:
        err_console.print(f"[bold red]error:[/] {escape(str(exc))}", soft_wrap=True)
        raise typer.Exit(exc.exit_code) from None


def _clean(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def print_json(obj: Any) -> None:
    """Print strict JSON (NaN/inf become strings) on stdout."""
    sys.stdout.write(json.dumps(_clean(obj), indent=2, ensure_ascii=False) + "\n")
    sys.stdout.flush()


@contextmanager
def progress_bar(description: str, *, total: int) -> Iterator[Any]:
    """A rich progress bar on stderr; yields ``update(done, total)``."""
    prog = Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                    TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(),
                    console=err_console, transient=True)
    task = prog.add_task(description, total=total)

    def update(done: int, tot: int) -> None:
        prog.update(task, completed=done, total=tot)

    with prog:
        yield update

"""Shared CLI plumbing: error mapping, JSON printing, progress bars, input and output checks."""

from __future__ import annotations

import json
import math
import os
import select
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

from puncture_rt.core.errors import PunctureError, UsageError

#: help texts are plain text: "[gains]" and 'include = ["tuned.toml"]' print as written, not as
#: rich markup that swallows them (typer's default); every Typer app of the CLI takes this
HELP_MARKUP: None = None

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
    except BrokenPipeError as exc:
        if not _stdout_gone():  # another pipe (a socket, a child process): a failure like any OSError
            _report_os_error(exc)
        # stdout's reader went away (`... --json | head`): that ends the command, as it ends
        # `git log | head`; stdout goes to /dev/null so that the exit's flush has nowhere to fail
        _drop_stdout()
        raise typer.Exit(0) from None
    except OSError as exc:  # a file-system failure no check foresaw: still one line, no traceback
        _report_os_error(exc)


def _report_os_error(exc: OSError) -> NoReturn:
    where = f"{exc.filename}: " if exc.filename else ""
    err_console.print(f"[bold red]error:[/] {escape(where + (exc.strerror or str(exc)))}", soft_wrap=True)
    raise typer.Exit(1) from None


def _stdout_gone() -> bool:
    """Whether stdout is a pipe whose reader has closed it (its write end then polls as an error)."""
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & select.POLLERR for _fd, ev in poller.poll(0))
    except (OSError, ValueError, AttributeError):  # no descriptor (a test's capture), no poll
        return False


def _drop_stdout() -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # stdout without a descriptor (a test's capture): nothing to redirect
        pass


def _clean(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def print_json(obj: Any, *, indent: int | None = 2) -> None:
    """Print strict JSON (NaN/inf become strings) on stdout (``indent=None``: one line, for JSON Lines)."""
    sys.stdout.write(json.dumps(_clean(obj), indent=indent, ensure_ascii=False) + "\n")
    sys.stdout.flush()


@contextmanager
def progress_bar(description: str, *, total: int) -> Iterator[Any]:
    """A rich progress bar on stderr; yields ``update(done, total)``."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn  # long jobs only, not --help

    prog = Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                    TextColumn("{task.percentage:>3.0f}%"), TimeRemainingColumn(),
                    console=err_console, transient=True)
    task = prog.add_task(description, total=total)

    def update(done: int, tot: int) -> None:
        prog.update(task, completed=done, total=tot)

    with prog:
        yield update


# --------------------------------------------------------------------------- input checks
def check_duration(duration_s: float | None, *, option: str = "--duration") -> None:
    """``--duration``: finite, > 0 and at most DURATION_MAX_S (24 h)."""
    from puncture_rt.config.scenario import DURATION_MAX_S

    if duration_s is None:
        return
    if not (math.isfinite(duration_s) and 0.0 < duration_s <= DURATION_MAX_S):
        raise UsageError(option=option, value=duration_s, rule=f"must be > 0 s and ≤ {DURATION_MAX_S:g} s (24 h)")


def check_rate(rate_hz: float | None, *, option: str = "--rate") -> None:
    """``--rate``: within RATE_MIN_HZ … RATE_MAX_HZ, with a period of whole ns."""
    from puncture_rt.config.controller import rate_problem

    if rate_hz is None:
        return
    why = rate_problem(rate_hz)
    if why is not None:
        raise UsageError(option=option, value=rate_hz, rule=why)


def output_problem(path: Path, *, force: bool, inputs: Iterable[str | Path | None] = (),
                   create: bool = False) -> str | None:
    """Why ``path`` must not be written, in a CLI user's words (None: it may); see :mod:`puncture_rt.core.output`."""
    from puncture_rt.core.output import Refusal, output_problem as _problem

    why = _problem(path, force=force, inputs=inputs, create=create)
    if why is None:
        return None
    if why.kind is Refusal.EXISTS:
        return "exists; pass --force to overwrite it"
    if why.kind is Refusal.INPUT:
        return why.reason + ", even with --force"
    return why.reason


def check_output(path: Path | None, *, option: str, force: bool,
                 inputs: Iterable[str | Path | None] = (), create: bool = False) -> None:
    """Raise UsageError naming ``option`` and the file when ``path`` must not be written.

    Called before the work starts; the writer then goes through
    :func:`puncture_rt.core.output.atomic_output`, which checks again and writes atomically.
    """
    if path is None:
        return
    why = output_problem(path, force=force, inputs=inputs, create=create)
    if why is not None:
        raise UsageError(option=option, value=str(path), rule=why)


def check_figure(path: Path | None, *, option: str) -> None:
    """Raise UsageError naming ``option`` when ``path`` is not a figure file name (.png, .pdf, .svg)."""
    from puncture_rt.core.output import figure_problem

    why = None if path is None else figure_problem(path)
    if why is not None:
        raise UsageError(option=option, value=str(path), rule=why)


def unique_path(path: Path) -> Path:
    """``path``, or ``stem-2.ext``, ``stem-3.ext``, ... when it exists (timestamped default names)."""
    if not path.exists():
        return path
    for k in range(2, 10_000):
        cand = path.with_name(f"{path.stem}-{k}{path.suffix}")
        if not cand.exists():
            return cand
    return path


def _law_name(value: str) -> str:
    """``--controller``'s parser: a registered law's name (config.laws), else click's bad-parameter error (exit 2)."""
    from puncture_rt.config import laws

    try:
        return laws.canonical(value)
    except laws.LawError as exc:
        raise typer.BadParameter(str(exc)) from None


def _law_names(incomplete: str) -> list[str]:
    """Shell completion of ``--controller``: the registered laws starting with ``incomplete``."""
    from puncture_rt.config import laws

    return [n for n in laws.names() if n.startswith(incomplete)]


def controller_option(help_text: str) -> Any:
    """A ``--controller/-c`` option taking a registered law (``puncture-rt config laws`` lists them).

    The names are read from the registry when the option is used or completed, not when the
    CLI starts: reading them imports every law's module and the installed plugins.
    """
    return typer.Option("--controller", "-c", help=help_text + " One of `puncture-rt config laws`.",
                        parser=_law_name, autocompletion=_law_names, metavar="LAW")

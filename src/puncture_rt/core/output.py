"""The output policy: whether a file may be written, and how every file is written.

One policy for every command and library writer (recordings, CSV, plots, tables,
patches, reports):

1. an input of the command is never written, not even with ``force`` (compared by
   device and inode, so symlinks and hard links to it are caught too);
2. an existing file is replaced only with ``force``;
3. the folder is checked writable before the work starts (a probe file is created and
   removed, which also refuses /proc and read-only mounts);
4. the bytes go to a temporary file in the same folder that is renamed over the target
   once complete (:func:`atomic_output`), so a failure leaves no partial or empty file;
5. every error names the file (:class:`OutputError`, :class:`WriteFailedError`).
"""

from __future__ import annotations

import enum
import os
import secrets
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import PunctureError

PathLike = str | os.PathLike[str]


class OutputError(PunctureError, OSError):
    """An output file is refused by the policy (exit 2: bad input, nothing was written).

    Parameters
    ----------
    path
        The refused file.
    reason
        Why, in words.
    """

    exit_code = 2

    def __init__(self, *, path: PathLike, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


class WriteFailedError(PunctureError, OSError):
    """Writing an output failed part-way (disk full, I/O error): exit 5, lost I/O.

    Through :func:`atomic_output` the target is left as it was (absent, or the previous
    file): the partial bytes were in a temporary file, which is removed.
    """

    exit_code = 5

    def __init__(self, *, path: PathLike, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: cannot write: {reason}")


class Refusal(enum.Enum):
    """Why a file must not be written."""

    INPUT = "input"          # it is an input of the command (never, even with force)
    EXISTS = "exists"        # it exists and force was not given
    NOT_FILE = "not_file"    # a directory, a device, a FIFO
    FOLDER = "folder"        # its folder cannot be written (or is not a folder)


@dataclass(frozen=True)
class Problem:
    """Why a file must not be written: the kind and the words (naming no CLI flag)."""

    kind: Refusal
    reason: str


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` are one file: same device and inode (links followed), else same resolved path."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, ValueError):
        try:
            return Path(a).resolve() == Path(b).resolve()
        except (OSError, ValueError, RuntimeError):
            return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def output_problem(path: PathLike, *, force: bool = False, inputs: Iterable[PathLike | None] = (),
                   create: bool = False) -> Problem | None:
    """Why ``path`` must not be written, or None when it may (see the module docstring).

    Parameters
    ----------
    path
        The file to write.
    force
        Replace an existing regular file.
    inputs
        Files the command reads (None entries are skipped); never written.
    create
        Create the missing folders (otherwise the nearest existing ancestor is probed
        and nothing is left behind).
    """
    p = Path(path)
    for inp in inputs:
        if inp is not None and same_file(p, inp):
            return Problem(Refusal.INPUT, f"is an input of this command ({inp}); refusing to write onto it")
    try:
        exists = p.exists() or p.is_symlink()
        is_dir = p.is_dir()
    except (OSError, ValueError) as exc:
        return Problem(Refusal.FOLDER, f"cannot be checked: {_reason(exc)}")
    if is_dir:
        return Problem(Refusal.NOT_FILE, "is a directory, expected a file name")
    if exists:
        if not p.is_file() and not (p.is_symlink() and not p.exists()):
            return Problem(Refusal.NOT_FILE, "exists and is not a regular file")
        if not force:
            return Problem(Refusal.EXISTS, "exists; refusing to overwrite it")
    return folder_problem(p.parent, create=create)


def folder_problem(folder: PathLike, *, create: bool = False) -> Problem | None:
    """Why no file can be created in ``folder`` (None: one can); with ``create`` it is made."""
    f = Path(folder)
    try:
        if create:
            f.mkdir(parents=True, exist_ok=True)
        probe = f
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        if not probe.is_dir():
            return Problem(Refusal.FOLDER, f"cannot write in folder {str(f)!r}: {str(probe)!r} is not a folder")
        fd, name = _create_temp(probe, ".puncture-rt-probe")
        os.close(fd)
        os.unlink(name)
    except (OSError, ValueError) as exc:
        return Problem(Refusal.FOLDER, f"cannot write in folder {str(f)!r}: {_reason(exc)}")
    return None


def check_output(path: PathLike, *, force: bool = False, inputs: Iterable[PathLike | None] = (),
                 create: bool = False) -> None:
    """Raise :class:`OutputError` naming ``path`` when it must not be written (:func:`output_problem`)."""
    why = output_problem(path, force=force, inputs=inputs, create=create)
    if why is not None:
        raise OutputError(path=path, reason=why.reason)


def _reason(exc: BaseException) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)


def _create_temp(folder: Path, stem: str, suffix: str = "") -> tuple[int, str]:
    """A new file in ``folder`` (O_EXCL, mode 0o666 & ~umask, like any file the user creates)."""
    for _ in range(100):
        name = os.path.join(folder, f"{stem}.{secrets.token_hex(4)}.part{suffix}")
        try:
            return os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), name
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name in {folder}")


def temp_path_for(path: PathLike) -> Path:
    """A new, empty temporary file beside ``path`` (same folder, so a rename is atomic; same suffix)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, name = _create_temp(p.parent, "." + p.name, p.suffix)
    os.close(fd)
    return Path(name)


def commit(tmp: PathLike, path: PathLike) -> None:
    """Move a finished temporary file onto ``path`` (atomic; the file's data is synced first)."""
    try:
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        discard(tmp)
        raise WriteFailedError(path=path, reason=f"{_reason(exc)}; the file was left as it was") from exc


def discard(tmp: PathLike) -> None:
    """Remove a temporary file (never raises)."""
    try:
        os.unlink(tmp)
    except OSError:
        pass


@contextmanager
def atomic_output(path: PathLike, *, force: bool = False, inputs: Iterable[PathLike | None] = ()) -> Iterator[Path]:
    """Write ``path`` through a temporary file: yields the temporary path, renames it on success.

    The policy is checked first (:func:`check_output`). On any exception the temporary
    file is removed and ``path`` is left as it was; an ``OSError`` that is not already a
    puncture-rt error becomes :class:`WriteFailedError` naming ``path``.

    Raises
    ------
    OutputError
        The policy refuses ``path``.
    WriteFailedError
        The write or the rename failed.
    """
    check_output(path, force=force, inputs=inputs, create=True)
    try:
        tmp = temp_path_for(path)
    except OSError as exc:
        raise OutputError(path=path, reason=f"cannot create a file in its folder: {_reason(exc)}") from None
    try:
        yield tmp
    except PunctureError:
        discard(tmp)
        raise
    except OSError as exc:
        discard(tmp)
        raise WriteFailedError(path=path, reason=f"{_reason(exc)}; the file was left as it was") from exc
    except BaseException:
        discard(tmp)
        raise
    commit(tmp, path)


def write_text(path: PathLike, text: str, *, force: bool = False, inputs: Iterable[PathLike | None] = ()) -> None:
    """Write a text file (UTF-8) through :func:`atomic_output`."""
    with atomic_output(path, force=force, inputs=inputs) as tmp:
        tmp.write_text(text, encoding="utf-8")


#: Figure formats every writer of plots takes (by suffix).
FIGURE_SUFFIXES: tuple[str, ...] = (".png", ".pdf", ".svg")


def figure_problem(path: PathLike) -> str | None:
    """Why ``path`` is not a figure file name (None: its suffix is one of :data:`FIGURE_SUFFIXES`)."""
    if Path(path).suffix.lower() not in FIGURE_SUFFIXES:
        return f"a figure is written as {', '.join(FIGURE_SUFFIXES)}; the name ends in {Path(path).suffix or 'nothing'!r}"
    return None


def save_figure(fig: Any, path: PathLike, *, dpi: int, force: bool = False,
                inputs: Iterable[PathLike | None] = ()) -> None:
    """Save a matplotlib figure through :func:`atomic_output` (format from the suffix).

    Raises
    ------
    OutputError
        The name is not a figure file (:func:`figure_problem`) or the policy refuses it.
    WriteFailedError
        The write failed; the file was left as it was.
    """
    why = figure_problem(path)
    if why is not None:
        raise OutputError(path=path, reason=why)
    with atomic_output(path, force=force, inputs=inputs) as tmp:
        fig.savefig(tmp, dpi=dpi, format=Path(path).suffix.lower().lstrip("."))


__all__ = ["FIGURE_SUFFIXES", "figure_problem", "save_figure", "write_text", "OutputError", "Problem", "Refusal", "WriteFailedError", "atomic_output", "check_output", "commit",
           "discard", "folder_problem", "output_problem", "same_file", "temp_path_for"]

"""The tuned gains patch: a TOML file with ``[gains]`` and ``[impedance]`` that a run file includes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from puncture_rt.core.errors import PunctureError
from puncture_rt.core.output import write_text


def patch_text(patch: Mapping[str, float], header: Sequence[str]) -> str:
    """TOML text of ``patch`` (dotted keys ``gains.x`` / ``impedance.y``), with a comment header."""
    lines = [f"# {h}" if h else "#" for h in header]
    for table in ("gains", "impedance"):
        keys = sorted(k for k in patch if k.startswith(table + "."))
        if not keys:
            continue
        lines += ["", f"[{table}]"]
        lines += [f"{k.split('.', 1)[1]} = {float(patch[k])!r}" for k in keys]
    return "\n".join(lines) + "\n"


def write_patch(path: Path, patch: Mapping[str, float], header: Sequence[str], *,
                inputs: Sequence[Path] = (), force: bool = False) -> None:
    """Write the patch by the output policy (:func:`~puncture_rt.core.output.write_text`).

    Never onto one of the run's ``inputs``, an existing file only with ``force``, and
    atomically: a failure (a full disk) leaves no empty or partial patch.

    Raises
    ------
    OutputError, WriteFailedError
        The policy refuses ``path``, or writing it failed.
    """
    write_text(path, patch_text(patch, header), force=force, inputs=inputs)


class WorseThanStartError(PunctureError, RuntimeError):
    """The tuned gains score worse than the starting point on the tune's own objective (issue 19: never worse).

    Exit code 1: the tune ran, but its result is not one to write.
    """

    exit_code = 1

    def __init__(self, *, before: float, after: float) -> None:
        self.before, self.after = before, after
        super().__init__(f"the tuned gains score worse than the starting point on the tune's own objective "
                         f"(cost {after:.4g} > {before:.4g}); no patch written (--accept-worse writes it)")


def check_never_worse(*, before: float, after: float, accept_worse: bool) -> None:
    """Raise :class:`WorseThanStartError` when ``after`` > ``before`` (costs), unless ``accept_worse``."""
    if after > before and not accept_worse:
        raise WorseThanStartError(before=before, after=after)

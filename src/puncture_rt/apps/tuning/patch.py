"""The tuned gains patch: a TOML file with ``[gains]`` and ``[impedance]`` that a run file includes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from puncture_rt.core.errors import ConfigError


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
                inputs: Sequence[Path] = ()) -> None:
    """Write the patch; refuses to overwrite one of the run's input files."""
    for p in inputs:
        if path.exists() and p.exists() and path.resolve() == p.resolve():
            raise ConfigError(source=path, field="", rule="is an input of this run; write the patch elsewhere")
    if path.exists() and path.is_dir():
        raise ConfigError(source=path, field="", rule="is a directory, expected a file name for the patch")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(patch_text(patch, header))

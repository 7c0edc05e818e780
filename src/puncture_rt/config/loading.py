"""Load run and rig files, apply command-line overrides, and resolve the pair that gets recorded."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from puncture_rt.config._base import apply_overrides, read_toml, validate
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig

EMBEDDED = "<embedded defaults>"


@dataclass(frozen=True, slots=True)
class LoadedConfig:
    """A resolved run: the run config, its rig, and where each came from."""

    run: RunConfig
    rig: RigConfig
    run_source: str
    rig_source: str

    def to_dict(self) -> dict[str, Any]:
        """The full resolved configuration, JSON-ready (recorded as MCAP metadata)."""
        return {
            "run_source": self.run_source,
            "rig_source": self.rig_source,
            "run": self.run.model_dump(mode="json"),
            "rig": self.rig.model_dump(mode="json"),
        }


def load_run(path: str | Path | None, *, overrides: list[str] | None = None) -> RunConfig:
    """Load a run file (None: the embedded defaults), with ``key=value`` overrides."""
    source = EMBEDDED if path is None else str(path)
    data: dict[str, Any] = {} if path is None else read_toml(path)
    apply_overrides(data, overrides or [], source=source)
    return validate(RunConfig, data, source=source)


def load_rig(path: str | Path | None) -> RigConfig:
    """Load a rig file (None: the embedded simulated rig)."""
    if path is None:
        return RigConfig()
    return validate(RigConfig, read_toml(path), source=path)


def resolve(
    run_path: str | Path | None,
    *,
    rig_path: str | Path | None = None,
    overrides: list[str] | None = None,
) -> LoadedConfig:
    """Load a run file and the rig it names; ``rig_path`` (``--rig``) wins over the file's choice."""
    run = load_run(run_path, overrides=overrides)
    chosen = Path(rig_path) if rig_path is not None else run.rig_path(
        Path(run_path) if run_path is not None else None
    )
    rig = load_rig(chosen)
    return LoadedConfig(
        run=run,
        rig=rig,
        run_source=EMBEDDED if run_path is None else str(run_path),
        rig_source=EMBEDDED if chosen is None else str(chosen),
    )

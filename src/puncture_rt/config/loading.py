"""Load run and rig files, apply command-line overrides, and resolve the pair that gets recorded."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from puncture_rt.config._base import apply_overrides, read_toml, validate
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import ConfigError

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


def merge_tables(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """Tables merge key by key; any other value in ``top`` replaces the one in ``base``."""
    out = dict(base)
    for k, v in top.items():
        out[k] = merge_tables(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def read_run_data(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A run file's table with its ``include = [...]`` files merged in.

    Included files (relative to the including file) apply in order, later ones over
    earlier ones, and the including file's own keys over all of them; so
    ``include = ["paper-cosine.toml", "tuned/aretdic.toml"]`` is the paper run with the
    tuned gains patch. A ``rig`` path in an included file stays relative to that file.
    """
    p = Path(path)
    data = read_toml(p)
    inc = data.pop("include", [])
    if not isinstance(inc, list) or not all(isinstance(i, str) for i in inc):
        raise ConfigError(source=p, field="include", rule="must be a list of file names")
    merged: dict[str, Any] = {}
    for name in inc:
        q = p.parent / name
        if q.resolve() in _seen or q.resolve() == p.resolve():
            raise ConfigError(source=p, field="include", rule=f"{name!r} includes itself")
        sub = read_run_data(q, (*_seen, p.resolve()))
        if isinstance(sub.get("rig"), str) and not Path(sub["rig"]).is_absolute():
            sub["rig"] = os.path.relpath(q.parent / sub["rig"], p.parent)
        merged = merge_tables(merged, sub)
    return merge_tables(merged, data)


def load_run(path: str | Path | None, *, overrides: list[str] | None = None) -> RunConfig:
    """Load a run file (None: the embedded defaults), with its includes and ``key=value`` overrides."""
    source = EMBEDDED if path is None else str(path)
    data: dict[str, Any] = {} if path is None else read_run_data(path)
    if overrides:
        apply_overrides(data, overrides, source=source, defaults=RunConfig().model_dump(mode="json"))
    return validate(RunConfig, data, source=source)


def check_run_on_rig(run: RunConfig, rig: RigConfig, *, run_source: str | Path) -> None:
    """The rules that need both files: the supervisor's output and limits must fit the rig.

    Raises
    ------
    ConfigError
        ``supervisor.safe_voltage_V`` lies outside the rig's commandable range (the
        amplifier's output range ∩ ±ao_range_V·gain), or a force or position limit lies
        beyond the sensor's range.
    """
    sup = run.supervisor
    lo, hi = rig.output_range_V
    safe = sup.safe_voltage_V
    if not lo <= safe <= hi:
        raise ConfigError(source=run_source, field="supervisor.safe_voltage_V",
                          rule=f"{safe:g} V is outside the rig's commandable range [{lo:g}, {hi:g}] V")
    # a limit past the sensor's range could never trip: the check would be silently off
    f_range = rig.force_sensor.range_uN
    if sup.force_max_uN > f_range:
        raise ConfigError(source=run_source, field="supervisor.force_max_uN",
                          rule=f"{sup.force_max_uN:g} µN is beyond the force sensor's range ±{f_range:g} µN")
    x_range = rig.position_sensor.range_um
    for name in ("position_min_um", "position_max_um"):
        v = getattr(sup, name)
        if abs(v) > x_range:
            raise ConfigError(source=run_source, field=f"supervisor.{name}",
                              rule=f"{v:g} µm is outside the position sensor's range ±{x_range:g} µm")


def load_rig(path: str | Path | None, *, named_by: str | Path | None = None) -> RigConfig:
    """Load a rig file (None: the embedded simulated rig).

    ``named_by`` is the run file whose ``rig`` key gave ``path``: a missing rig file is
    then reported against that key, where the user has to fix it.
    """
    if path is None:
        return RigConfig()
    if named_by is not None and not Path(path).exists():
        raise ConfigError(source=named_by, field="rig", rule=f"rig file not found: {path}")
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
    rig = load_rig(chosen, named_by=run_path if rig_path is None else None)
    check_run_on_rig(run, rig, run_source=EMBEDDED if run_path is None else str(run_path))
    return LoadedConfig(
        run=run,
        rig=rig,
        run_source=EMBEDDED if run_path is None else str(run_path),
        rig_source=EMBEDDED if chosen is None else str(chosen),
    )


def resolve_on_rig(
    run_path: str | Path,
    rig: RigConfig,
    *,
    rig_source: str,
    overrides: list[str] | None = None,
) -> LoadedConfig:
    """Load a run file onto a rig built in code (e.g. :func:`~puncture_rt.config.rig.with_sensor_headroom`).

    The run's limits are checked against *this* rig, as :func:`resolve` checks them against
    the rig file: widened supervisor limits need the widened sensors they are checked on.

    Parameters
    ----------
    run_path
        The run file.
    rig
        The rig to run on.
    rig_source
        How to name the rig in metadata and messages (it has no file).
    overrides
        ``key.path=value`` overrides of the run file.
    """
    run = load_run(run_path, overrides=overrides)
    check_run_on_rig(run, rig, run_source=str(run_path))
    return LoadedConfig(run=run, rig=rig, run_source=str(run_path), rig_source=rig_source)

"""What the I/O process of ``run`` is started with (picklable: it crosses the spawn)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from puncture_rt.config.run import ZSTD_LEVEL_DEFAULT
from puncture_rt.service import ring as R


@dataclass
class IoArgs:
    """Everything the I/O process needs (picklable).

    Attributes
    ----------
    spec
        The ring to attach to.
    out_path
        MCAP file; None: do not record.
    t0_wall_ns
        Wall-clock run start, ns since the epoch.
    compression, chunk_size, zstd_level
        Recorder settings.
    config
        The resolved configuration (metadata ``"run"``).
    phase_names
        Names indexed by the samples' ``phase``.
    run_extra
        More metadata ``"run"`` entries.
    telemetry
        None: off. Else ``rig_name``, ``batch_ms``, ``status_hz``, ``commands_enabled``,
        ``zenoh_config`` (path or None), ``zenoh_overrides`` (dict or None).
    cpus
        CPUs to run on (None: leave as is).
    parent_pid
        The loop process.
    """

    spec: R.RingSpec
    out_path: str | None
    t0_wall_ns: int
    compression: str
    chunk_size: int
    config: dict[str, Any]
    phase_names: list[str]
    run_extra: dict[str, Any] = field(default_factory=dict)
    zstd_level: int = ZSTD_LEVEL_DEFAULT
    telemetry: dict[str, Any] | None = None
    cpus: set[int] | None = None
    parent_pid: int = 0

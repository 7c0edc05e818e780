"""The options of one ``run`` (:func:`puncture_rt.service.realtime.run`), as one frozen value."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from puncture_rt.run.summary import RunSummary


@dataclass(frozen=True)
class RunOptions:
    """How to run the scenario in real time (every field has the default ``run`` gives it).

    Attributes
    ----------
    controller
        Overrides the run's controller.
    duration_s
        Scenario length override, s.
    rate_hz
        Loop rate override, Hz (sets gains.dt_s).
    out_path
        MCAP file; None with ``record``: a timestamped file under recording.out_dir.
    record
        Record to MCAP (also needs ``recording.enabled``).
    rt
        Try the real-time setup steps (best effort).
    require_rt
        Refuse to start unless every real-time step succeeds.
    zenoh_config
        Zenoh JSON5 config file for telemetry.
    zenoh_overrides
        ``{"dotted/key": value}`` applied on top of it (see ``telemetry.session.load_config``).
    arm_s
        Time spent armed (sensors read, output safe) before the start, s.
    timing
        Stamp per-part times (read, control, write, hand-off) and the whole tick's;
        ``"tick"``: the whole tick's alone, so that its figure holds no stamps of the parts.
    install_signals
        SIGINT/SIGTERM request an orderly stop (main thread only).
    start_method
        multiprocessing start method of the I/O process (``spawn``: the caller's main
        module must be import-safe, i.e. guarded by ``if __name__ == "__main__"``).
    on_start
        Called once everything is open, just before the clock starts, with
        ``{"out", "telemetry", "rate_hz"}`` (the CLI prints a line).
    wait_for_start
        Stay ARMED (sensors read, output safe, recorded and published) until a remote
        ``start``; after a fault stay up, latched, for a remote ``recover``. Only a stop
        (SIGINT/SIGTERM, remote ``stop``, the I/O process) ends the run.
    cycles
        With ``wait_for_start``: how many arm/start/stop cycles (one per embryo) the process
        serves, None: until a stop while armed, a signal or a lost I/O process. Each cycle
        gets a fresh body (controller, phases, supervisor) on the same rig, ring, I/O
        process and telemetry, and its own file (``<stem>-c001.mcap``, ...). 1 (the
        default): one run, recorded to ``out_path`` itself.
    on_cycle
        Called with each finished cycle's summary (sessions only); the last is also returned.
    """

    controller: str | None = None
    duration_s: float | None = None
    rate_hz: float | None = None
    out_path: Path | None = None
    record: bool = True
    rt: bool = True
    require_rt: bool = False
    zenoh_config: str | None = None
    zenoh_overrides: dict[str, Any] | None = None
    arm_s: float = 0.05
    timing: bool | Literal["tick"] = True
    install_signals: bool = True
    start_method: str = "spawn"
    on_start: Callable[[dict[str, Any]], None] | None = None
    wait_for_start: bool = False
    cycles: int | None = 1
    on_cycle: Callable[[RunSummary], None] | None = None

    @property
    def session(self) -> bool:
        """A session of cycles (``wait_for_start`` and ``cycles`` other than 1)."""
        return self.wait_for_start and self.cycles != 1

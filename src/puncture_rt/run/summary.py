"""The typed summary of a run, the same object for ``simulate`` (lockstep) and ``run`` (fixed rate).

:class:`RunSummary` is what :func:`puncture_rt.run.clocks.lockstep.simulate` and
:func:`puncture_rt.service.realtime.run` return, what the CLI prints and what the MCAP file
stores as metadata ``"summary"``. :meth:`RunSummary.to_dict` is its JSON form (``--json``):
one flat object, documented in ``docs/realtime.md`` ("Summary"):

* every run: ``controller, scenario, rig, clock, final_state, fault, stop_reason,
  interrupted, samples_recorded, limited_ticks, ticks, gap_ticks, missed_periods,
  remote_commands, output_safe, wall_s, realtime_factor, out`` and the tracking metrics
  ``overall, phases`` (``windows`` when asked for);
* ``run`` only (``clock = "fixed_rate"``): the :class:`RealtimeReport` fields ``rate_hz,
  overrun, backend, duration_s, timing, parts, rt_setup, notes, telemetry, io_dead,
  start_time_ns, samples_emitted, ring, io, io_error, recording_complete, loop_lost``.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ForceMetrics(_Frozen):
    """RMSE and MAX of e_f = f − f_d (µN, and mN), and the count of non-finite errors."""

    rmse_uN: float | None = None
    max_uN: float | None = None
    rmse_mN: float | None = None
    max_mN: float | None = None
    non_finite: int = 0


class PositionMetrics(_Frozen):
    """RMSE and MAX of e_p = x − x_d (µm), and the count of non-finite errors."""

    rmse_um: float | None = None
    max_um: float | None = None
    non_finite: int = 0


class MetricsBlock(_Frozen):
    """Tracking metrics of one block of running samples (overall, a phase or a window).

    ``index`` is set for a phase, ``window_s`` for a window
    (see :func:`puncture_rt.analysis.metrics.summarize`).
    """

    samples: int = 0
    duration_s: float = 0.0
    t_start_s: float | None = None
    t_end_s: float | None = None
    force: ForceMetrics = ForceMetrics()
    position: PositionMetrics = PositionMetrics()
    index: int | None = None
    window_s: list[float] | None = None


class FaultReport(_Frozen):
    """The supervisor check that tripped (``value`` is the string "nan" when not finite)."""

    check: str
    value: float | str
    limit: float
    t_ns: int
    seq: int

    def line(self) -> str:
        """``FAULT force_limit: 1734.7 µN > 1500 µN at t = 6.0005 s (seq 60005)``: check, value, limit, time, seq."""
        from puncture_rt.blocks.supervisor import fault_line

        return fault_line(self.check, self.value, self.limit, self.t_ns, self.seq)


class RealtimeReport(BaseModel):
    """What only the fixed-rate clock, the ring and the I/O process report.

    The I/O process merges its counters into the summary; keys it adds beyond these are
    kept (``extra="allow"``) so that a newer I/O process never breaks the end of a run.
    """

    model_config = ConfigDict(extra="allow", frozen=True)

    rate_hz: float
    overrun: str
    backend: str = ""
    duration_s: float = 0.0
    timing: dict[str, Any] = {}
    parts: dict[str, dict[str, float]] | None = None
    rt_setup: list[dict[str, Any]] = []
    notes: list[str] = []
    telemetry: dict[str, Any] | None = None
    io_dead: str | None = None
    start_time_ns: int = 0
    samples_emitted: int = 0
    ring: dict[str, int] = {}
    io: dict[str, Any] | None = None
    io_error: str | None = None
    recording_error: str | None = None  # the I/O process lost the file (e.g. "No space left on device (ENOSPC)")
    samples_kept: int | None = None     # samples the file holds after such a loss
    recording_complete: bool | None = None
    loop_lost: bool = False


class RunSummary(_Frozen):
    """The summary of one run; see the module docstring for the JSON form.

    Attributes
    ----------
    clock
        ``lockstep``, ``replay`` or ``fixed_rate``.
    final_state
        Lifecycle state at the end (``finished`` or ``fault``).
    fault
        The latched fault, if the run ended in one.
    stop_reason
        Why the run stopped (``scenario complete``, ``SIGINT``, ``remote stop``, ...).
    interrupted
        A signal stopped the run.
    ticks
        Executed ticks; ``missed_periods`` the deadlines the clock skipped and
        ``gap_ticks`` the running ticks that followed a skip (the gap policy's).
    output_safe
        The last write succeeded and put the output at the safe voltage.
    realtime
        Fixed-rate clock only.
    """

    controller: str
    scenario: str
    rig: str
    clock: str
    final_state: str
    fault: FaultReport | None = None
    stop_reason: str | None = None
    interrupted: bool = False
    samples_recorded: int = 0
    limited_ticks: int = 0
    ticks: int = 0
    gap_ticks: int = 0
    missed_periods: int = 0
    remote_commands: int = 0
    output_safe: bool = True
    wall_s: float = 0.0
    realtime_factor: float | None = None
    out: str | None = None
    overall: MetricsBlock | None = None
    phases: dict[str, MetricsBlock] = {}
    windows: dict[str, MetricsBlock] | None = None
    realtime: RealtimeReport | None = None

    @property
    def ended_in_fault(self) -> bool:
        """The run ended with a latched fault."""
        return self.fault is not None and self.final_state == "fault"

    def with_metrics(self, metrics: dict[str, Any]) -> "RunSummary":
        """A copy with the tracking metrics of :func:`~puncture_rt.analysis.metrics.summarize`."""
        return self.model_copy(update={
            "overall": MetricsBlock.model_validate(metrics["overall"]) if metrics.get("overall") else None,
            "phases": {k: MetricsBlock.model_validate(v) for k, v in (metrics.get("phases") or {}).items()},
            "windows": ({k: MetricsBlock.model_validate(v) for k, v in metrics["windows"].items()}
                        if metrics.get("windows") is not None else None)})

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: one flat object (the fixed-rate report's fields at the top level)."""
        d = self.model_dump(mode="python", exclude={"realtime", "overall", "phases", "windows"})
        d["fault"] = self.fault.model_dump() if self.fault is not None else None
        d["overall"] = _block(self.overall) if self.overall is not None else {}
        d["phases"] = {k: _block(v) for k, v in self.phases.items()}
        if self.windows is not None:
            d["windows"] = {k: _block(v) for k, v in self.windows.items()}
        if self.realtime is not None:
            d.update(self.realtime.model_dump(mode="python"))
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RunSummary":
        """Parse the JSON form (the inverse of :meth:`to_dict`)."""
        own = set(cls.model_fields) - {"realtime"}
        core = {k: v for k, v in d.items() if k in own}
        rest = {k: v for k, v in d.items() if k not in own}
        if not core.get("overall"):
            core.pop("overall", None)
        if rest:
            core["realtime"] = RealtimeReport.model_validate(rest)
        return cls.model_validate(core)

    def __getitem__(self, key: str) -> Any:
        """Read a key of the JSON form (:meth:`to_dict`), for scripts written against it."""
        return self.to_dict()[key]


def _block(b: MetricsBlock) -> dict[str, Any]:
    d = b.model_dump(mode="python")
    if b.index is None:
        d.pop("index")
    if b.window_s is None:
        d.pop("window_s")
    return d

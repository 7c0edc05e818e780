"""The typed summary of a run, the same object for ``simulate`` (lockstep) and ``run`` (fixed rate).

:class:`RunSummary` is what :func:`puncture_rt.run.clocks.lockstep.simulate` and
:func:`puncture_rt.service.realtime.run` return, what the CLI prints and what the MCAP file
stores as metadata ``"summary"``. :meth:`RunSummary.to_dict` is its JSON form (``--json``):
one flat object, documented in ``docs/realtime.md`` ("Summary"):

* every run: ``controller, scenario, rig, clock, final_state, fault, stop_reason,
  interrupted, samples_recorded, limited_ticks, ticks, gap_ticks, missed_periods,
  remote_commands, output_safe, output_v, wall_s, realtime_factor, out`` and the tracking metrics
  ``overall, phases`` (``windows`` when asked for);
* ``run`` only (``clock = "fixed_rate"``): the :class:`RealtimeReport` fields ``rate_hz,
  overrun, backend, duration_s, timing, parts, rt_setup, notes, telemetry, io_dead,
  start_time_ns, samples_emitted, ring, io, io_error, recording_complete, loop_lost``.

Every part is a typed model (``extra="forbid"``): the loop process builds the summary, the
I/O process adds the tracking metrics and its own report with :meth:`RunSummary.with_metrics`
and :meth:`RunSummary.with_realtime`, never by merging dicts.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict

from puncture_rt.analysis.session import SessionSummary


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
        from puncture_rt.blocks.fault import fault_line

        return fault_line(self.check, self.value, self.limit, self.t_ns, self.seq)


class TimingReport(_Frozen):
    """The fixed-rate clock's timing (:meth:`~puncture_rt.run.clocks.fixed_rate.TimingStats.summary`).

    Lateness is the tick's start after its deadline, µs; the percentiles are absent when
    no tick ran. ``missed_periods`` counts every skipped deadline, ``running_missed_periods``
    those inside the running window (None: a remote start, the window is not known ahead),
    ``max_consecutive_missed`` the longest run of skipped deadlines with no tick between.
    """

    ticks: int = 0
    missed_periods: int = 0
    late_ticks: int = 0
    pace_errors: int = 0
    lateness_max_us: float = 0.0
    idle_calls: int = 0
    idle_total_ms: float = 0.0
    idle_max_us: float = 0.0
    idle_late_calls: int = 0
    lateness_p50_us: float | None = None
    lateness_p99_us: float | None = None
    lateness_p999_us: float | None = None
    lateness_mean_us: float | None = None
    percentile_ticks: int | None = None
    running_missed_periods: int | None = None
    running_ticks: int = 0
    max_consecutive_missed: int = 0
    period_ns: int = 0
    busy_wait_ns: int = 0

    @property
    def running_missed_share(self) -> float:
        """Share of the RUNNING periods that were missed, 0–1 (0 when none ran)."""
        missed = self.running_missed_periods or 0
        total = missed + self.running_ticks
        return missed / total if total else 0.0


class PartTiming(_Frozen):
    """One timed part of the tick (read, control, write, handoff, tick), µs; ``count`` stamps."""

    last_us: float
    mean_us: float
    median_us: float
    p99_us: float
    max_us: float
    count: int


class RtStep(_Frozen):
    """One real-time setup step (affinity, SCHED_FIFO, mlockall, gc) and its outcome."""

    step: str
    ok: bool
    detail: str


class TelemetryReport(_Frozen):
    """The I/O process's Zenoh side: opened or not (``error``), its endpoints."""

    enabled: bool = False
    ok: bool = False
    error: str | None = None
    endpoints: list[str] = []


class IoTelemetry(TelemetryReport):
    """:class:`TelemetryReport` at the end of the run: errors and the publisher's counters."""

    errors: int = 0
    stats: dict[str, int] | None = None


class IoReport(_Frozen):
    """What the I/O process wrote: samples and events, seq gaps it saw, its telemetry."""

    samples_written: int = 0
    events_written: int = 0
    seq_gaps: int = 0
    telemetry: IoTelemetry = IoTelemetry()


class RingCounters(_Frozen):
    """The shared-memory ring's counters at the end (:meth:`~puncture_rt.service.ring.SharedRing.counters`)."""

    samples_written: int = 0
    samples_read: int = 0
    sample_drops: int = 0
    events_written: int = 0
    events_read: int = 0
    event_drops: int = 0
    capacity: int = 0
    event_capacity: int = 0


class RealtimeReport(_Frozen):
    """What only the fixed-rate clock, the ring and the I/O process report.

    ``watchdog`` is the deadline watchdog policy the run used (``strict`` or ``tolerant``,
    see docs/realtime.md, "Watchdog policy"), ``missed_deadlines_max`` its limit and
    ``advice`` what to do next after a watchdog fault, or after a session check's fault
    when at least 5 % of the periods were missed (the host starved the loop).
    """

    rate_hz: float
    overrun: str
    backend: str = ""
    watchdog: str = "strict"
    missed_deadlines_max: int = 0
    duration_s: float = 0.0
    timing: TimingReport = TimingReport()
    parts: dict[str, PartTiming] | None = None
    rt_setup: list[RtStep] = []
    notes: list[str] = []
    telemetry: TelemetryReport | None = None
    io_dead: str | None = None
    start_time_ns: int = 0
    samples_emitted: int = 0
    ring: RingCounters = RingCounters()
    io: IoReport | None = None
    io_error: str | None = None
    recording_error: str | None = None  # the I/O process lost the file (e.g. "No space left on device (ENOSPC)")
    samples_kept: int | None = None     # samples the file holds after such a loss
    recording_complete: bool | None = None
    loop_lost: bool = False
    advice: str | None = None  # what to do next after a watchdog fault, or a session check's on a starved loop
    cycle: int = 1  # the cycle of a session (run --wait-for-start), from 1

    def measured_parts(self) -> dict[str, PartTiming]:
        """The tick parts that were timed at least once (a part never stamped is not shown as 0 µs)."""
        return {k: v for k, v in (self.parts or {}).items() if v.count > 0}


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
    output_v
        The amplifier command the rig last applied, V (what a crash test compares with the
        run file's ``supervisor.safe_voltage_V``).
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
    output_v: float | None = None
    wall_s: float = 0.0
    session: SessionSummary | None = None  # a puncture session's per-embryo summary (analysis.session)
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

    def with_session(self, session: SessionSummary | None) -> "RunSummary":
        """A copy with the per-embryo summary of :func:`~puncture_rt.analysis.session.session_summary`."""
        return self.model_copy(update={"session": session})

    def with_metrics(self, metrics: dict[str, Any]) -> "RunSummary":
        """A copy with the tracking metrics of :func:`~puncture_rt.analysis.metrics.summarize`."""
        return self.model_copy(update={
            "overall": MetricsBlock.model_validate(metrics["overall"]) if metrics.get("overall") else None,
            "phases": {k: MetricsBlock.model_validate(v) for k, v in (metrics.get("phases") or {}).items()},
            "windows": ({k: MetricsBlock.model_validate(v) for k, v in metrics["windows"].items()}
                        if metrics.get("windows") is not None else None)})

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: one flat object (the fixed-rate report's fields at the top level)."""
        d = self.model_dump(mode="python", exclude={"realtime", "overall", "phases", "windows", "session"})
        if self.session is not None:
            d["session"] = self.session.model_dump(mode="python")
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
        """Parse the JSON form (the inverse of :meth:`to_dict`); unknown keys are refused."""
        own = set(cls.model_fields) - {"realtime"}
        core = {k: v for k, v in d.items() if k in own}
        rest = {k: v for k, v in d.items() if k not in own}
        if not core.get("overall"):
            core.pop("overall", None)
        if rest:
            core["realtime"] = RealtimeReport.model_validate(rest)
        return cls.model_validate(core)

    def with_realtime(self, **update: Any) -> "RunSummary":
        """A copy whose :class:`RealtimeReport` has the fields ``update`` names replaced (validated)."""
        if self.realtime is None:
            raise ValueError("not a fixed-rate run: no realtime report to update")
        rt = RealtimeReport.model_validate({**self.realtime.model_dump(), **update})
        return self.model_copy(update={"realtime": rt})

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

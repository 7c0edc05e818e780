"""The lockstep clock: simulated time advances by exactly Δt per tick, as fast as the CPU allows.

Used by ``simulate``, the tests, sweeps and tuning. Deterministic for a seed.

Two clocks live here, both :class:`~puncture_rt.run.driver.Clock`:

* :class:`LockstepClock`: tick k at k·Δt. A stall (the ``late_tick`` fault) moves the
  simulated time on, so the following deadlines are skipped and reported as ``missed``
  exactly as the fixed-rate clock's ``skip`` policy reports them.
* :class:`ReplayClock`: the tick times of a recorded run (or any schedule), replayed in
  lockstep: the method of docs/realtime.md for host stalls. After the schedule it goes on
  at Δt.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from puncture_rt.analysis.metrics import summarize
from puncture_rt.analysis.session import session_summary
from puncture_rt.config.laws import canonical
from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.rig import Backend
from puncture_rt.core.errors import ConfigError
from puncture_rt.run.driver import BlockFn, Blocks, Clock, Run, TickFn, run_metadata
from puncture_rt.run.sinks import BlockSink
from puncture_rt.run.summary import RunSummary
from puncture_rt.tick.compose import build_body
from puncture_rt.core.sample import SAMPLE_DTYPE

if TYPE_CHECKING:
    from puncture_rt.recording.background import BackgroundRecorder

Progress = Callable[[int, int], None]


class LockstepClock:
    """Tick k at t = k·Δt, as fast as the CPU allows.

    Parameters
    ----------
    period_ns
        Δt, ns.
    max_ticks
        Executed ticks at most.
    progress, progress_total
        Called every ``progress_total // 100`` ticks with (ticks, total).
    """

    name = "lockstep"

    def __init__(self, period_ns: int, *, max_ticks: int, progress: Progress | None = None,
                 progress_total: int = 0) -> None:
        self.period_ns = int(period_ns)
        self.max_ticks = int(max_ticks)
        self.progress = progress
        self.progress_total = progress_total
        self._stall_ns = 0

    def stall(self, duration_ns: int) -> None:
        """The current tick takes ``duration_ns`` longer: the simulated time moves on."""
        self._stall_ns += int(duration_ns)

    def run(self, tick: TickFn) -> None:
        """Tick until ``tick`` returns False or ``max_ticks`` ran (see :class:`~puncture_rt.run.driver.Clock`)."""
        self.run_blocks(tick, None)

    def run_blocks(self, tick: TickFn, block: BlockFn | None) -> None:
        """As :meth:`run`, and whole blocks of ticks through ``block`` whenever it takes them.

        A block runs at most up to the next progress report, so reports (and a stop
        asked for by a signal) come as often as tick by tick would bring them.
        """
        period = self.period_ns
        progress = self.progress
        total = self.progress_total
        report = max(total // 100, 1)
        k = 0
        late = 0
        missed = 0
        seq = 0
        while seq < self.max_ticks:
            if block is not None and not late and not missed:
                end = self.max_ticks if progress is None else min(self.max_ticks, (seq // report + 1) * report)
                n_block = end - seq
                done, keep = block(seq, k, n_block)
                if done:
                    seq += done
                    k += done
                    if not keep:
                        break
                    if self._stall_ns:  # pragma: no cover - stalls come from fault injection, which keeps per-tick
                        missed, late = divmod(self._stall_ns, period)
                        k += missed
                        self._stall_ns = 0
                    if progress is not None and seq % report == 0:
                        progress(min(seq, total), total)
                    continue
            keep = tick(seq, k, k * period + late, late, missed)
            seq += 1
            if not keep:
                break
            k += 1
            late = missed = 0
            if self._stall_ns:
                # the next tick starts at the end of the stall; passed deadlines are skipped (policy skip)
                missed, late = divmod(self._stall_ns, period)
                k += missed
                self._stall_ns = 0
            if progress is not None and seq % report == 0:
                progress(min(seq, total), total)
        if progress is not None:
            progress(total, total)


@dataclass(frozen=True, slots=True)
class TickTime:
    """One recorded tick: start time since t0 (ns), lateness (ns) and periods skipped before it."""

    t_ns: int
    lateness_ns: int
    missed: int


class ReplayClock:
    """Replay recorded tick times in lockstep, then go on at Δt.

    Parameters
    ----------
    period_ns
        Δt, ns.
    times
        The schedule, in order (e.g. :func:`tick_times` of a recording).
    max_ticks
        Executed ticks at most (schedule included).
    """

    name = "replay"

    def __init__(self, period_ns: int, times: Sequence[TickTime], *, max_ticks: int) -> None:
        self.period_ns = int(period_ns)
        self.times = list(times)
        self.max_ticks = int(max_ticks)
        self._stall_ns = 0

    def stall(self, duration_ns: int) -> None:
        """An injected stall on top of the recorded ones: the rest of the schedule moves later."""
        self._stall_ns += int(duration_ns)

    def run(self, tick: TickFn) -> None:
        """Tick through the schedule, then at Δt, until ``tick`` returns False."""
        period = self.period_ns
        seq = 0
        k = 0
        shift_k = 0      # whole periods the injected stalls moved the schedule by
        for tt in self.times:
            if seq >= self.max_ticks:
                return
            late = tt.lateness_ns
            missed = tt.missed
            if self._stall_ns:
                add, rem = divmod(self._stall_ns + late, period)
                shift_k += add
                missed += add
                late = rem
                self._stall_ns = 0
            k = (tt.t_ns - tt.lateness_ns) // period + shift_k
            if not tick(seq, k, k * period + late, late, missed):
                return
            seq += 1
        k += 1
        while seq < self.max_ticks:
            late = missed = 0
            if self._stall_ns:
                missed, late = divmod(self._stall_ns, period)
                k += missed
                self._stall_ns = 0
            if not tick(seq, k, k * period + late, late, missed):
                return
            seq += 1
            k += 1


def tick_times(samples: np.ndarray, period_ns: int) -> list[TickTime]:
    """The tick schedule of recorded samples: times, lateness and the periods skipped before each.

    The deadline index of a tick is (t_ns − lateness_ns)/Δt; the gap to the previous
    tick's index, minus one, is what the fixed-rate clock reported as ``missed``.
    """
    t = samples["t_ns"].astype(np.int64)
    late = samples["lateness_ns"].astype(np.int64)
    k = (t - late + period_ns // 2) // period_ns
    missed = np.zeros(len(k), dtype=np.int64)
    if len(k) > 1:
        missed[1:] = np.maximum(np.diff(k) - 1, 0)
    return [TickTime(int(a), int(b), int(c)) for a, b, c in zip(t.tolist(), late.tolist(), missed.tolist())]


def stall_schedule(period_ns: int, n_ticks: int, stalls: dict[int, int]) -> list[TickTime]:
    """A synthetic schedule of ``n_ticks`` ticks: after tick i a stall of ``stalls[i]`` ns.

    The tick after a stall starts at its end, with the passed deadlines skipped, as the
    fixed-rate clock's ``skip`` policy runs it.
    """
    out: list[TickTime] = []
    k = 0
    late = 0
    missed = 0
    for i in range(n_ticks):
        out.append(TickTime(k * period_ns + late, late, missed))
        k += 1
        late = missed = 0
        d = stalls.get(i, 0)
        if d:
            missed, late = divmod(d, period_ns)
            k += missed
    return out


@dataclass
class SimResult:
    """What a lockstep run produced."""

    summary: RunSummary
    samples: np.ndarray
    phase_names: list[str]
    events: list[dict[str, Any]] = field(default_factory=list)
    out_path: Path | None = None
    wall_s: float = 0.0


def require_simulated(cfg: LoadedConfig, *, command: str) -> None:
    """Refuse a hardware rig in a lockstep command (``simulate``, ``sweep``, ``tune``, ``reproduce``, ...).

    Lockstep has no real-time pacing: on a hardware rig it would drive the amplifier as
    fast as the host can write. Raises ConfigError (exit 2) naming the rig file.
    """
    require_sim_backend(cfg.rig.backend.value, source=cfg.rig_source, command=command)


def require_sim_backend(backend: str, *, source: str, command: str, hint: str = "use `run`") -> None:
    """:func:`require_simulated` for a rig table not yet validated (its ``backend`` value)."""
    if backend != Backend.SIM.value:
        raise ConfigError(source=source, field="backend",
                          rule=f"{command} runs lockstep and needs the 'sim' backend, got {backend!r} "
                               f"(a hardware rig never runs in lockstep); {hint}")


# why: the library's keyword API (the CLI, apps, scripts and tests call it so): one keyword per option;
# over 80 lines with the docstring that documents each (the body is ~60)
def simulate(
    cfg: LoadedConfig,
    *,
    controller: str | None = None,
    duration_s: float | None = None,
    out_path: Path | None = None,
    progress: Progress | None = None,
    keep_samples: bool = True,
    tick_schedule: Sequence[TickTime] | None = None,
    arm_ticks: int = 0,
    block: bool = True,
    observe: Callable[[np.ndarray], None] | None = None,
) -> SimResult:
    """Run the configured scenario on the simulated rig in lockstep.

    Parameters
    ----------
    cfg
        Resolved run + rig configuration.
    controller
        Overrides the run's controller.
    duration_s
        Stops the scenario early (or runs the last phase longer), s.
    out_path
        MCAP file to record every sample to; None records nothing.
    progress
        Called now and then with (ticks done, ticks total).
    keep_samples
        Keep the samples in memory (``SimResult.samples``) and compute the tracking
        metrics; False for long runs that only record.
    tick_schedule
        Replay these tick times (:class:`ReplayClock`) instead of k·Δt.
    arm_ticks
        Stay ARMED until deadline index ``arm_ticks`` before the automatic START, as
        ``run`` does for its ``arm_s`` (0: start on the first tick).
    block
        Run whole blocks of RUNNING ticks inside compiled code where possible (the
        default); False ticks one by one through the same kernels (bit-identical
        results; for tests and benchmarks).
    observe
        Called with every block of samples as it is produced, in order (any states).
        The block is lent when ``keep_samples`` is False: valid only during the call.
        For consumers that reduce the samples as they come (the sweep runner's metrics)
        instead of keeping them.

    Returns
    -------
    SimResult
        ``summary`` is the typed :class:`~puncture_rt.run.summary.RunSummary`.
    """
    require_simulated(cfg, command="simulate")  # every lockstep command comes through here
    run = cfg.run
    name = canonical(controller or run.controller)  # a registered law's name (config.laws)
    t0_wall_ns = time.time_ns()
    got = _Collected(keep_samples, observe)
    sink = got.sink
    body = build_body(cfg, sink, controller=name)
    phase_names = got.phase_names = body.seqn.names
    run_ns = body.seqn.nominal_ns
    if duration_s is not None:
        run_ns = body.seqn.limit_ns = round(duration_s * 1e9)
    dt_ns = round(run.gains.dt_s * 1e9)
    total = run_ns // dt_ns
    # the running ticks (+1 for the tick that stops), the longest stop ramp, and the
    # longest wait for a safe write after a fault
    limit = total + 1 + body.stop_ramp_ticks_max
    clock: Clock
    whole: Blocks | None = None
    if tick_schedule is not None:
        clock = ReplayClock(dt_ns, tick_schedule, max_ticks=limit + 10_000)
    else:
        lockstep = LockstepClock(dt_ns, max_ticks=limit + 10_000, progress=progress, progress_total=total)
        clock = lockstep
        if block:  # whole blocks of ticks in compiled code, rows straight into the sink's buffer
            whole = Blocks(lockstep, sink)
    if out_path is not None:  # opened last: a failure before the run leaves no file
        got.recorder = _recorder(cfg, out_path, t0_wall_ns, keep_samples)
    recorder = got.recorder
    blocks = got.blocks
    try:  # all or nothing: no partial recording after a failure (a full disk, a bug)
        if recorder is not None:  # the resolved config's dump costs ms: only for a recording
            resolved, extra = run_metadata(cfg, name, clock.name, start_time_ns=t0_wall_ns)
            recorder.write_run_metadata(resolved, phase_names, extra)
        run_obj = Run(body, clock, arm_ticks=arm_ticks, blocks=whole)
        body.rig.open()
        try:
            run_obj.execute()
            sink.flush()
        finally:
            body.rig.close()
        samples = np.concatenate(blocks) if blocks else np.zeros(0, dtype=SAMPLE_DTYPE)
        summary = run_obj.summary(controller=name, scenario=run.scenario.name, rig=cfg.rig.name,
                                  samples_recorded=sink.count, out=str(out_path) if out_path is not None else None)
        if keep_samples:
            metrics = summarize(samples, phase_names)
            summary = summary.with_metrics(metrics).with_session(
                session_summary(samples, phase_names, run.scenario, metrics["phases"]))
        if recorder is not None:
            recorder.close(summary.to_dict())
    except BaseException:
        if recorder is not None:  # the writer thread stops; the temporary file is removed
            recorder.abort()
        raise
    return SimResult(summary=summary, samples=samples, phase_names=phase_names, events=got.events,
                     out_path=out_path, wall_s=run_obj.wall_s)


class _Collected:
    """What a lockstep run produces, as it comes: samples kept and observed, events; both recorded."""

    def __init__(self, keep_samples: bool, observe: Callable[[np.ndarray], None] | None) -> None:
        self.keep_samples = keep_samples
        self.observe = observe
        self.blocks: list[np.ndarray] = []
        self.events: list[dict[str, Any]] = []
        self.recorder: BackgroundRecorder | None = None
        self.phase_names: list[str] = []
        self.sink = BlockSink(self.on_block, self.on_event, copy=keep_samples)

    def on_block(self, chunk: np.ndarray) -> None:
        """A block of samples, in order."""
        if self.keep_samples:
            self.blocks.append(chunk)
        if self.observe is not None:
            self.observe(chunk)
        if self.recorder is not None:
            self.recorder.write_samples(chunk, self.phase_names)

    def on_event(self, t_ns: int, seq: int, kind: str, detail: dict[str, object]) -> None:
        """An event (after the samples before it)."""
        self.sink.flush()
        self.events.append({"t_ns": t_ns, "seq": seq, "kind": kind, "detail": detail})
        if self.recorder is not None:
            self.recorder.write_event(t_ns, seq, kind, detail)


def _recorder(cfg: LoadedConfig, out_path: Path, t0_wall_ns: int, keep_samples: bool) -> BackgroundRecorder:
    """The run's MCAP recording on a writer thread (atomic: a temporary file beside ``out_path``)."""
    from puncture_rt.recording.writer import McapRecorder  # the MCAP writer: only a recording needs it

    from puncture_rt.recording.background import BackgroundRecorder

    rec = cfg.run.recording
    # recording on a writer thread: zstd compresses on the other core while the tick runs; atomic:
    # a temporary file beside out_path, renamed by close, removed by abort
    return BackgroundRecorder(McapRecorder(
        out_path, t0_ns=t0_wall_ns, compression=rec.compression,
        chunk_size=rec.chunk_size_bytes, zstd_level=rec.zstd_level, atomic=True),
        copy=not keep_samples)  # kept samples are the sink's own copies, never reused


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel of the hot path; return the seconds it took.

    Runs 10 ms lockstep simulations of the embedded defaults: in blocks, tick by tick (the
    one-call tick of ``run`` on the simulated rig), and with a fault injected (the HAL's
    read and write around ``body_core``, as on any other rig). ``run`` calls it before its
    clock starts, so no kernel is compiled inside the real-time loop.
    """
    from puncture_rt.config.loading import resolve

    t0 = time.perf_counter()
    cfg = resolve(None)
    simulate(cfg, duration_s=0.01, keep_samples=False)
    simulate(cfg, duration_s=0.01, keep_samples=False, block=False)
    faulty = resolve(None, overrides=['faults=[{kind="force_offset", at_s=0.0, duration_s=0.005, value=0.0}]'])
    simulate(faulty, duration_s=0.01, keep_samples=False, block=False)
    return time.perf_counter() - t0

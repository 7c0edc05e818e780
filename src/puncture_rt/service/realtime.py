"""``run``: the loop body on the fixed-rate clock, with the ring, the I/O process and signals.

Order of a run (each step can fail cleanly before the next starts):

1. build and open the rig (a missing NI driver or device raises HardwareError here,
   before any file or process exists); with ``require_rt`` probe the real-time steps;
2. create the shared-memory ring and start the I/O process (spawn), which opens the
   MCAP file and Zenoh and reports ready;
3. real-time setup of this process (affinity, SCHED_FIFO, mlockall, gc), each step
   reported; SIGINT/SIGTERM handlers that request an orderly stop;
4. the run driver (:class:`~puncture_rt.run.driver.Run`) on the fixed-rate clock: arm
   (sensors read, safe output) for ``arm_s``, start (or wait for a remote start), run
   the scenario, stop ramp, finished, or fault (latched: the run ends, or with
   ``wait_for_start`` waits for a remote recover);
5. undo the real-time setup, hand the summary to the I/O process, which drains the
   ring, closes the file with the summary and sends the merged summary back.

In the loop process nothing touches files, sockets or logging while the clock runs.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import select
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from puncture_rt.config.controller import rate_problem
from puncture_rt.config.laws import canonical
from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.run import OverrunPolicy
from puncture_rt.core.errors import RecordingError, UsageError
from puncture_rt.core.compile import jit
from puncture_rt.hal.rig import Rig, make_rig
from puncture_rt.service import ring as R
from puncture_rt.run.driver import Run, TickFn, run_metadata
from puncture_rt.run.clocks.fixed_rate import (PART_NAMES, FixedRateClock, PartTimer, TimedRig, TimedSink, realtime_section,
                                         spin_ns)
from puncture_rt.service.io_process import IoArgs, count_kept, io_main
from puncture_rt.core.lifecycle import Command, State, command_from_code
from puncture_rt.run.clocks.lockstep import warm_up
from puncture_rt.run.clocks.rt_setup import RealtimeSetup, loop_steps, other_cpus
from puncture_rt.config.run import WatchdogPolicy
from puncture_rt.run.summary import PartTiming, RealtimeReport, RingCounters, RtStep, RunSummary, TelemetryReport, TimingReport
from puncture_rt.service.gains import apply_gain
from puncture_rt.service.watchdog import resolve_watchdog, watchdog_advice
from puncture_rt.tick.compose import build_body

_HEARTBEAT_STALE_NS = 3_000_000_000
#: the I/O process's exit and heartbeat are checked at every 16th poll (every 1024 ticks,
#: 0.1 s at 10 kHz): the check is a system call, costlier than the rest of a poll, and the
#: heartbeat's own threshold is 3 s; stop requests and commands are taken at every poll
_LIVENESS_MASK = 1023
# the control block's slots, bound once (the poll reads them at every 64th tick)
_H_STATE, _H_LAST_SEQ, _H_STOP_REQ = R.STATE, R.LAST_SEQ, R.STOP_REQ
_H_CMD_HEAD, _H_CMD_TAIL, _H_IO_HEARTBEAT_NS = R.CMD_HEAD, R.CMD_TAIL, R.IO_HEARTBEAT_NS
_FINISH_STALE_NS = 15_000_000_000  # the I/O process beats while waiting and closing; 15 s: it is stopped


def with_rate(cfg: LoadedConfig, rate_hz: float) -> LoadedConfig:
    """The configuration with ``gains.dt_s = 1/rate_hz`` (``--rate``).

    Raises
    ------
    UsageError
        The rate is outside the controllers' range (config.controller.RATE_MIN_HZ …
        RATE_MAX_HZ, the range a run file's ``gains.dt_s`` may take) or its period is not
        a whole number of ns.
    """
    why = rate_problem(rate_hz)
    if why is not None:
        raise UsageError(option="rate_hz", value=rate_hz, rule=why)
    gains = cfg.run.gains.model_copy(update={"dt_s": round(1e9 / rate_hz) * 1e-9})
    run = cfg.run.model_copy(update={"gains": gains})
    return LoadedConfig(run=run, rig=cfg.rig, run_source=cfg.run_source, rig_source=cfg.rig_source)


def default_out_path(cfg: LoadedConfig, controller: str) -> Path:
    """``<recording.out_dir>/<YYYYmmdd-HHMMSS>-<controller>-<scenario>.mcap``."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path(cfg.run.recording.out_dir) / f"{stamp}-{controller}-{cfg.run.scenario.name}.mcap"


def run(cfg: LoadedConfig, *, controller: str | None = None, duration_s: float | None = None,
        rate_hz: float | None = None, out_path: Path | None = None, record: bool = True,
        rt: bool = True, require_rt: bool = False, zenoh_config: str | None = None,
        zenoh_overrides: dict[str, Any] | None = None, arm_s: float = 0.05,
        timing: bool | Literal["tick"] = True, install_signals: bool = True, start_method: str = "spawn",
        on_start: Callable[[dict[str, Any]], None] | None = None, wait_for_start: bool = False,
        cycles: int | None = 1, on_cycle: Callable[[RunSummary], None] | None = None) -> RunSummary:
    """Run the scenario in real time and return the typed summary.

    Parameters
    ----------
    cfg
        Resolved run + rig configuration.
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
        process and telemetry, and its own file (:func:`cycle_path`: ``<stem>-c001.mcap``,
        ...). 1 (the default): one run, recorded to ``out_path`` itself.
    on_cycle
        Called with each finished cycle's summary (sessions only); the last is also returned.
    start_method
        multiprocessing start method of the I/O process (``spawn``: the caller's main
        module must be import-safe, i.e. guarded by ``if __name__ == "__main__"``).

    Raises
    ------
    HardwareError
        The rig cannot be opened.
    RealtimeSetupError
        ``require_rt`` and a step was refused.
    RecordingError
        The I/O process could not open the recording.
    ConfigError
        ``telemetry.commands_enabled`` without Zenoh access control / authentication.
    UsageError
        Bad rate or duration.
    """
    if rate_hz is not None:
        cfg = with_rate(cfg, rate_hz)
    if duration_s is not None and not duration_s > 0:
        raise UsageError(option="duration_s", value=duration_s, rule="must be > 0 s")
    run_cfg = cfg.run
    name = canonical(controller or run_cfg.controller)  # a registered law's name (config.laws)
    name_s = name
    if cycles is not None and not cycles >= 1:
        raise UsageError(option="cycles", value=cycles, rule="must be ≥ 1 (None: until a stop)")
    if cycles != 1 and not wait_for_start:
        raise UsageError(option="cycles", value=cycles, rule="needs wait_for_start (each cycle waits for a remote start)")
    if wait_for_start and not (run_cfg.telemetry.enabled and run_cfg.telemetry.commands_enabled):
        raise UsageError(option="wait_for_start", value=True,
                         rule="needs telemetry.enabled and telemetry.commands_enabled (remote start)")
    period_ns = round(run_cfg.gains.dt_s * 1e9)
    loop = run_cfg.loop

    if jit.ENABLED:
        warm_up()  # compile or load every kernel now: never inside the real-time loop
    with jit.arena() as rig_arena:  # the body's containers join the rig's (build_body)
        rig: Rig = make_rig(cfg.rig, seed=run_cfg.seed, period_ns=period_ns)
    rig.open()
    ring: R.SharedRing | None = None
    proc: Any = None
    conn: Any = None
    try:
        if require_rt:
            probe = RealtimeSetup(cpu=loop.cpu, priority=loop.priority, require=True, steps=loop_steps(loop.scheduler))
            probe.apply()
            probe.undo()
        cfg, watchdog = resolve_watchdog(cfg, rig.backend)
        run_cfg = cfg.run
        policy = loop.overrun
        notes: list[str] = []
        if watchdog.policy is WatchdogPolicy.TOLERANT:
            notes.append(f"watchdog tolerant (simulated rig): trips after {watchdog.missed_deadlines_max} "
                         "consecutive missed periods; every missed period is counted")
        if policy is OverrunPolicy.HARDWARE_PACED and not rig.hardware_paced:
            notes.append("overrun=hardware_paced but the rig has no hardware sample clock: using skip")
            policy = OverrunPolicy.SKIP
        elif rig.hardware_paced and policy is not OverrunPolicy.HARDWARE_PACED:
            notes.append(f"rig is hardware-timed: overrun={policy.value} replaced by hardware_paced")
            policy = OverrunPolicy.HARDWARE_PACED

        ring = R.SharedRing.create(loop.ring_capacity, 256)  # the body adds the fault's black box
        arena_mark = rig_arena.used if rig_arena is not None else 0
        cyc = _Parts.build(cfg, ring, rig, rig_arena, name, timing, duration_s)
        phase_names = cyc.body.seqn.names
        session = wait_for_start and cycles != 1

        path: Path | None = None
        if record and run_cfg.recording.enabled:
            path = Path(out_path) if out_path is not None else default_out_path(cfg, name_s)
            if path.exists() and path.is_dir():
                raise UsageError(option="out_path", value=str(path), rule="is a directory")
            path.parent.mkdir(parents=True, exist_ok=True)
        base = path  # a session's files are named after it: <stem>-c001.mcap, ...
        if session and path is not None:
            path = free_cycle_path(path, 1)
        tel = run_cfg.telemetry
        telemetry = None
        if tel.enabled or zenoh_config is not None:  # a bad --zenoh-config is an error, never "telemetry off"
            _check_zenoh(zenoh_config, zenoh_overrides, commands=tel.enabled and tel.commands_enabled)
        if tel.enabled:
            telemetry = {"rig_name": tel.rig_name or cfg.rig.name, "batch_ms": tel.batch_ms,
                         "status_hz": tel.status_hz, "commands_enabled": tel.commands_enabled,
                         "zenoh_config": zenoh_config, "zenoh_overrides": zenoh_overrides}
        loop_cpu = loop.cpu if loop.cpu is not None else max(os.sched_getaffinity(0))
        t0_wall = time.time_ns()
        resolved, run_extra = run_metadata(cfg, name, _FixedRate.name, rate_hz=1e9 / period_ns,
                                           overrun=policy.value, command="run", start_time_ns=t0_wall,
                                           wait_for_start=wait_for_start)
        args = IoArgs(spec=ring.spec, out_path=str(path) if path else None, t0_wall_ns=t0_wall,
                      compression=run_cfg.recording.compression.value,
                      chunk_size=run_cfg.recording.chunk_size_bytes, zstd_level=run_cfg.recording.zstd_level,
                      config=resolved, phase_names=phase_names,
                      run_extra=run_extra,
                      telemetry=telemetry, cpus=other_cpus(loop_cpu) if rt else None, parent_pid=os.getpid())
        ctx: Any = mp.get_context(start_method)
        conn, child = ctx.Pipe()
        proc = ctx.Process(target=io_main, args=(args, child), name="puncture-rt-io", daemon=True)
        proc.start()
        child.close()
        ready = _wait_ready(conn, proc, path)
        if on_start is not None:
            on_start({"out": str(path) if path else None, "telemetry": ready.get("telemetry"),
                      "rate_hz": 1e9 / period_ns})

        index = 1
        while True:
            head0 = ring.written
            run_obj, report, commands = _run_clock(cfg, cyc.body, rig, cyc.trig, cyc.timer if timing else None, ring,
                                                   proc, policy, period_ns, arm_s, rt, require_rt, install_signals,
                                                   wait_for_start, head0)
            core = run_obj.summary(controller=name, scenario=run_cfg.scenario.name, rig=cfg.rig.name,
                                   samples_recorded=ring.written - head0, out=str(path) if path else None)
            t0_run = int(ring.hdr[R.T0_WALL_NS]) or t0_wall  # 0: the clock never ticked
            fault = core.fault
            report = report.model_copy(update={
                "backend": cfg.rig.backend.value, "start_time_ns": t0_run, "cycle": index,
                "notes": notes + rig.backend.notes(),  # e.g. a cleared watchdog expiration, a fault's hint
                "telemetry": TelemetryReport.model_validate(ready["telemetry"]),
                "watchdog": watchdog.policy.value, "missed_deadlines_max": watchdog.missed_deadlines_max,
                "advice": watchdog_advice(fault.check, policy=watchdog.policy.value, limit=fault.limit,
                                          rate_hz=report.rate_hz) if fault is not None else None})
            more = (session and (cycles is None or index < cycles) and not run_obj.interrupted
                    and not commands.session_end and commands.io_dead is None and not ring.hdr[R.IO_ERROR])
            nxt = free_cycle_path(base, index + 1) if more and base is not None else None
            final = _finish(core.model_copy(update={"realtime": report}), ring, proc, conn,
                            next_cycle={"index": index + 1, "out_path": str(nxt) if nxt else None} if more else None)
            rt_final = final.realtime
            assert rt_final is not None  # _finish keeps the report
            if not rt_final.recording_complete and (rt_final.io_dead or rt_final.io_error):
                _end_io(proc, wait_s=1.0)  # a stopped or dead I/O process: nothing more will reach the file
                final = final.with_realtime(samples_kept=count_kept(str(path) if path else None))
                more = False
            if on_cycle is not None and session:
                on_cycle(final)
            if not more:
                return final
            # the next cycle: a fresh body (controller, phases, supervisor) on the same rig, ring and I/O process
            hdr = ring.hdr
            hdr[R.T0_WALL_NS] = 0
            hdr[R.STOP_REQ] = 0
            hdr[R.STOP_ACK] = 0
            hdr[R.LOOP_DONE] = 0  # last: the I/O process waits for it before it drains the next cycle
            rig.backend.begin_cycle()  # the new clock starts at t_ns = 0 (the sim rig: a fresh embryo)
            if rig_arena is not None:
                rig_arena.used = arena_mark  # the old body's containers are given up: reuse their floats
            cyc = _Parts.build(cfg, ring, rig, rig_arena, name, timing, duration_s)
            path = nxt
            index += 1
    finally:
        rig.close()
        if ring is not None and proc is not None and not ring.hdr[R.LOOP_DONE]:
            # interrupted before or during the clock: let the I/O process close the file
            ring.hdr[R.LOOP_DONE] = 1
            try:
                conn.send({"summary": None, "aborted": True})
            except OSError:
                pass  # I/O process already gone
        if proc is not None:
            _end_io(proc)
        if conn is not None:
            conn.close()
        if ring is not None:
            ring.close()


def cycle_path(path: Path, index: int) -> Path:
    """The file of cycle ``index`` of a session: ``<stem>-c<index:03d><suffix>`` beside ``path``."""
    return path.with_name(f"{path.stem}-c{index:03d}{path.suffix}")


def free_cycle_path(path: Path, index: int) -> Path:
    """:func:`cycle_path`, moved on to the next free index when a file is there (never overwritten)."""
    p = cycle_path(path, index)
    while p.exists():
        index += 1
        p = cycle_path(path, index)
    return p


class _Parts:
    """A cycle's loop body with its part timing: built anew for each cycle of a session."""

    def __init__(self, body: Any, trig: TimedRig | None, timer: PartTimer) -> None:
        self.body = body
        self.trig = trig
        self.timer = timer

    @classmethod
    def build(cls, cfg: LoadedConfig, ring: R.SharedRing, rig: Rig, arena: Any, name: str,
              timing: bool | Literal["tick"], duration_s: float | None) -> "_Parts":
        timer = PartTimer(PART_NAMES)
        trig = TimedRig(rig, timer) if timing is True else None
        sink: Any = TimedSink(ring, timer) if timing is True else ring
        body = build_body(cfg, sink, controller=name, rig=trig if trig is not None else rig,  # type: ignore[arg-type]
                          arena=arena)
        if duration_s is not None:
            body.seqn.limit_ns = round(duration_s * 1e9)
        return cls(body, trig, timer)


def _end_io(proc: Any, wait_s: float = 5.0) -> None:
    """Let the I/O process exit, else end it: every wait is bounded (a SIGSTOPped child ignores SIGTERM)."""
    proc.join(timeout=wait_s)
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout=1.0)
    if proc.is_alive():
        proc.kill()  # SIGKILL also ends a stopped process; multiprocessing's exit hook would wait forever
        proc.join(timeout=1.0)


def _check_zenoh(zenoh_config: str | None, overrides: dict[str, Any] | None, *, commands: bool) -> None:
    """The Zenoh config loads; remote commands also need access control and authentication (ConfigError)."""
    from puncture_rt.telemetry.session import check_command_config, load_config

    zcfg = load_config(zenoh_config, overrides=overrides, role="service")
    if commands:
        check_command_config(zcfg, source=zenoh_config or "<zenoh defaults>")


def _wait_ready(conn: Any, proc: Any, path: Path | None) -> dict[str, Any]:
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        if conn.poll(0.05):
            try:
                msg: dict[str, Any] = conn.recv()
            except EOFError:
                break
            if not msg.get("ok"):
                raise RecordingError(path=path or "<none>", reason=f"I/O process failed: {msg.get('error')}")
            return msg
        if not proc.is_alive():
            break
    proc.join(timeout=1.0)
    raise RecordingError(path=path or "<none>", reason=f"I/O process did not start (exit code {proc.exitcode}); "
                                                       "a script calling run() needs an `if __name__ == '__main__':` guard")


def _finish(summary: RunSummary, ring: R.SharedRing, proc: Any, conn: Any,
            next_cycle: dict[str, Any] | None = None) -> RunSummary:
    """Hand the typed summary to the I/O process; return the one it completed and wrote.

    The I/O process adds the tracking metrics and its own report
    (:meth:`RunSummary.with_metrics`, :meth:`RunSummary.with_realtime`); when it cannot,
    the summary comes back with ``recording_complete`` False and the reason.
    """
    summary = summary.with_realtime(ring=RingCounters.model_validate(ring.counters()))
    rt = summary.realtime
    assert rt is not None
    if rt.io_dead:
        return summary.with_realtime(recording_complete=False)
    try:
        conn.send({"summary": summary, "next": next_cycle})
    except OSError:
        return summary.with_realtime(recording_complete=False)
    io_error: str | None
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        if conn.poll(0.1):
            try:
                msg = conn.recv()
            except EOFError:
                io_error = "I/O process closed its pipe before sending the summary"
                break
            if msg.get("ok"):
                final: RunSummary = msg["summary"]
                return final
            io_error = str(msg.get("error"))
            break
        if not proc.is_alive():
            io_error = f"I/O process exited (code {proc.exitcode}) before closing the file"
            break
        if time.monotonic_ns() - ring.hdr[R.IO_HEARTBEAT_NS] > _FINISH_STALE_NS:
            io_error = "I/O process stopped responding while closing the file"
            break
    else:
        io_error = "I/O process did not close the file in time"
    return summary.with_realtime(io_error=io_error, recording_complete=False)


def _run_ns(body: Any) -> int:
    """Planned running time: the ``--duration`` cap, else the phases' nominal total, ns."""
    limit = body.seqn.limit_ns
    return int(limit if limit is not None else body.seqn.nominal_ns)


class _RingCommands:
    """The loop's side of the ring's control block (a :class:`~puncture_rt.run.driver.CommandPort`).

    Publishes the state and last seq, takes the I/O process's stop requests and the
    remote-command mailbox (every poll), watches the I/O process (its exit, its
    heartbeat: every 1024 ticks); only header reads/writes, and a ``poll(2)`` of the
    process's sentinel. A poll with nothing pending is a few header accesses: it runs
    at 1.6 % of the ticks, often enough to set the tick's p99.
    """

    def __init__(self, ring: R.SharedRing, proc: Any, clock: FixedRateClock | None = None) -> None:
        self.ring = ring
        self.clock = clock
        self.hdr = ring.hdr
        self.proc = proc
        self.io_dead: str | None = None
        self.stop_taken = 0
        self.session_end = False
        sentinel = getattr(proc, "sentinel", None)
        self._exit_poll: Any = None
        if sentinel is not None:  # readable once the process has exited: cheaper than waitpid via exitcode
            self._exit_poll = select.poll()
            self._exit_poll.register(sentinel, select.POLLIN)

    def poll(self, run: Run, seq: int, t_ns: int, state: State) -> None:
        hdr = self.hdr
        hdr[_H_STATE] = state  # an IntEnum: an int
        hdr[_H_LAST_SEQ] = seq
        if seq == 0:
            self._publish_t0()
        if seq & _LIVENESS_MASK == 0 and self.io_dead is None:
            self._watch_io(run)
        if hdr[_H_STOP_REQ] and not self.stop_taken:  # stop first: no queued command can delay it
            self._take_stop(run, seq, t_ns)
        if hdr[_H_CMD_HEAD] > hdr[_H_CMD_TAIL]:  # the mailbox holds a command (SharedRing.next_command)
            self._drain(run, seq, t_ns)

    def _publish_t0(self) -> None:
        """The wall time of the clock's t0 (the samples' t_ns = 0), for the I/O process's log times.

        The clock sets t0 (monotonic) just before the first tick; the wall time is that
        instant on the system clock, so a sample's log time is its own wall time.
        """
        clock = self.clock
        if clock is not None and not self.hdr[R.T0_WALL_NS]:
            self.hdr[R.T0_WALL_NS] = clock.t0_ns + (time.time_ns() - time.monotonic_ns())

    def _watch_io(self, run: Run) -> None:
        """The I/O process has exited or its heartbeat is stale: stop the run, saying which."""
        ep = self._exit_poll
        exited = bool(ep.poll(0)) if ep is not None else self.proc.exitcode is not None
        if exited or time.monotonic_ns() - self.hdr[_H_IO_HEARTBEAT_NS] > _HEARTBEAT_STALE_NS:
            code = self.proc.exitcode
            self.io_dead = f"I/O process died (exit code {code})" if exited else "I/O process stopped responding"
            run.request_stop(self.io_dead)

    def _take_stop(self, run: Run, seq: int, t_ns: int) -> None:
        """The I/O process asks for a stop (its SIGTERM, a remote stop, a lost recording)."""
        hdr = self.hdr
        req = hdr[_H_STOP_REQ]
        self.stop_taken = req
        # a stop while no puncture runs (armed, waiting; or a latched fault) ends a session of
        # cycles; a stop of a running cycle ends that cycle only (run --wait-for-start)
        self.session_end = req != R.STOP_REMOTE or run.body.state in (State.ARMED, State.FAULT)
        if req == R.STOP_REMOTE:
            run.remote(Command.STOP, seq=seq, t_ns=t_ns)
        run.request_stop(R.STOP_REASONS.get(req, "stop requested"))
        hdr[_H_STATE] = int(run.body.state)
        hdr[R.STOP_ACK] = req

    def _drain(self, run: Run, seq: int, t_ns: int) -> None:
        """Take every queued remote command (the mailbox is bounded)."""
        hdr = self.hdr
        ring = self.ring
        cseq, code = ring.next_command()
        while cseq:
            cmd = command_from_code(code)
            if cmd is Command.SET:  # a live gain change, validated by the I/O process: lands between ticks
                ok = run.stop_reason is None and apply_gain(run.body.ctl, hdr[R.SET_PARAM], ring.hdr_f[R.SET_VALUE])
                if ok:
                    run.remote_commands += 1
                    hdr[R.SET_PARAM] = seq  # where it landed, for the I/O process's gain_change event
                    hdr[R.SET_VALUE] = t_ns
            else:
                ok = cmd is not None and run.stop_reason is None and run.remote(cmd, seq=seq, t_ns=t_ns)
            hdr[_H_STATE] = int(run.body.state)
            ring.ack_command(cseq, ok)
            cseq, code = ring.next_command()


class _FixedRate:
    """The fixed-rate clock as a driver :class:`~puncture_rt.run.driver.Clock`, with part timing."""

    name = "fixed_rate"

    def __init__(self, clock: FixedRateClock, trig: TimedRig | None, timer: PartTimer | None) -> None:
        self.clock = clock
        self.period_ns = clock.period_ns
        self.trig = trig
        self.timer = timer

    def stall(self, duration_ns: int) -> None:
        spin_ns(duration_ns)

    def run(self, tick: TickFn) -> None:
        trig = self.trig
        timer = self.timer
        if timer is None:
            self.clock.run(tick)
            return
        pc = time.perf_counter_ns

        def timed(seq: int, k: int, t_ns: int, late: int, missed: int) -> bool:
            t = pc()
            if trig is not None:  # None: the tick is timed alone (timing="tick")
                trig.t_start = t
            keep = tick(seq, k, t_ns, late, missed)
            timer.add(4, pc() - t)
            return keep

        self.clock.run(timed)


def _run_clock(cfg: LoadedConfig, body: Any, rig: Rig, trig: TimedRig | None, timer: PartTimer | None,
               ring: R.SharedRing, proc: Any, policy: OverrunPolicy, period_ns: int, arm_s: float, rt: bool,
               require_rt: bool, install_signals: bool, wait_for_start: bool,
               head0: int = 0) -> tuple[Run, RealtimeReport, "_RingCommands"]:
    """Real-time part: set up, tick until finished/fault, undo. No I/O in here."""
    loop = cfg.run.loop
    clock = FixedRateClock(period_ns, policy=policy, busy_wait_ns=loop.busy_wait_ns,
                           stats_capacity=min(1 << 22, _run_ns(body) // period_ns + 200_000),
                           pace=rig.wait_sample if policy is OverrunPolicy.HARDWARE_PACED else None,
                           pace_missed=lambda: rig.backend.missed_clocks,  # hardware clocks missed -> periods
                           idle=body.idle)  # the slack's work: the HAL's idle hook, the sim's noise-block switch
    hdr = ring.hdr
    n_run = _run_ns(body) // period_ns
    commands = _RingCommands(ring, proc, clock)
    run_obj = Run(body, _FixedRate(clock, trig, timer), arm_ticks=max(1, round(arm_s * 1e9 / period_ns)),
                  wait_for_start=wait_for_start, commands=commands)
    setup = (RealtimeSetup(cpu=loop.cpu, priority=loop.priority, require=require_rt, steps=loop_steps(loop.scheduler))
             if rt else None)
    try:
        with realtime_section(clock, setup):
            run_obj.execute(signals=install_signals)
    finally:
        hdr[R.STATE] = int(body.state)
        hdr[R.LAST_SEQ] = body.last_seq
        hdr[R.LOOP_DONE] = 1
    stats = clock.stats
    timing = TimingReport.model_validate({
        **stats.summary(), "running_ticks": run_obj.running_ticks, "period_ns": period_ns,
        "busy_wait_ns": clock.busy_wait_ns, "max_consecutive_missed": stats.max_consecutive,
        "running_missed_periods": (stats.missed_in(run_obj.k_start, run_obj.k_start + n_run)
                                   if run_obj.k_start >= 0 else None)})
    report = RealtimeReport(
        rate_hz=1e9 / period_ns, overrun=policy.value, duration_s=_run_ns(body) * 1e-9, io_dead=commands.io_dead,
        timing=timing,
        parts=({k: PartTiming.model_validate(v) for k, v in timer.summary().items()} if timer is not None else None),
        rt_setup=[RtStep.model_validate(r) for r in setup.report] if setup is not None else [],
        samples_emitted=ring.written - head0)
    return run_obj, report, commands

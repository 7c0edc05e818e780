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

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from puncture_rt.config.controller import rate_problem
from puncture_rt.config.laws import canonical
from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.run import OverrunPolicy, WatchdogPolicy
from puncture_rt.core.compile import jit
from puncture_rt.core.errors import UsageError
from puncture_rt.hal.rig import Rig, make_rig
from puncture_rt.run.clocks.lockstep import warm_up
from puncture_rt.run.clocks.rt_setup import RealtimeSetup, loop_steps, other_cpus
from puncture_rt.run.driver import run_metadata
from puncture_rt.run.summary import RunSummary, TelemetryReport
from puncture_rt.service import ring as R
from puncture_rt.service.cycle import CycleParts, FixedRateDriverClock, LoopEnv, run_cycle
from puncture_rt.service.io_link import check_zenoh, end_io, finish, start_io, wait_ready
from puncture_rt.service.io_process import IoArgs, count_kept
from puncture_rt.service.run_options import RunOptions
from puncture_rt.service.watchdog import Watchdog, resolve_watchdog, watchdog_advice

__all__ = ["RunOptions", "cycle_path", "default_out_path", "free_cycle_path", "run", "run_with", "with_rate"]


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


# why: the library's keyword API (the CLI, apps, scripts and tests call it so); one keyword
# per RunOptions field, packed at once; run_with takes the options object
def run(cfg: LoadedConfig, *, controller: str | None = None, duration_s: float | None = None,
        rate_hz: float | None = None, out_path: Path | None = None, record: bool = True,
        rt: bool = True, require_rt: bool = False, zenoh_config: str | None = None,
        zenoh_overrides: dict[str, Any] | None = None, arm_s: float = 0.05,
        timing: bool | Literal["tick"] = True, install_signals: bool = True, start_method: str = "spawn",
        on_start: Callable[[dict[str, Any]], None] | None = None, wait_for_start: bool = False,
        cycles: int | None = 1, on_cycle: Callable[[RunSummary], None] | None = None) -> RunSummary:
    """Run the scenario in real time and return the typed summary (:func:`run_with`).

    Parameters
    ----------
    cfg
        Resolved run + rig configuration.
    controller, duration_s, rate_hz, out_path, record, rt, require_rt, zenoh_config, zenoh_overrides, arm_s, \
timing, install_signals, start_method, on_start, wait_for_start, cycles, on_cycle
        The fields of :class:`~puncture_rt.service.run_options.RunOptions` (see there).

    Raises
    ------
    PunctureError
        As :func:`run_with` says.
    """
    return run_with(cfg, RunOptions(
        controller=controller, duration_s=duration_s, rate_hz=rate_hz, out_path=out_path, record=record, rt=rt,
        require_rt=require_rt, zenoh_config=zenoh_config, zenoh_overrides=zenoh_overrides, arm_s=arm_s,
        timing=timing, install_signals=install_signals, start_method=start_method, on_start=on_start,
        wait_for_start=wait_for_start, cycles=cycles, on_cycle=on_cycle))


def run_with(cfg: LoadedConfig, opts: RunOptions) -> RunSummary:
    """Run the scenario in real time with ``opts``; the typed summary (the last cycle's, in a session).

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
    cfg, name = _checked(cfg, opts)
    period_ns = round(cfg.run.gains.dt_s * 1e9)
    if jit.ENABLED:
        warm_up()  # compile or load every kernel now: never inside the real-time loop
    with jit.arena() as rig_arena:  # the body's containers join the rig's (build_body)
        rig: Rig = make_rig(cfg.rig, seed=cfg.run.seed, period_ns=period_ns)
    rig.open()
    io = _IoHandles()
    try:
        if opts.require_rt:
            loop = cfg.run.loop
            probe = RealtimeSetup(cpu=loop.cpu, priority=loop.priority, require=True, steps=loop_steps(loop.scheduler))
            probe.apply()
            probe.undo()
        cfg, watchdog = resolve_watchdog(cfg, rig.backend)
        policy, notes = _overrun_policy(cfg, rig, watchdog)
        io.ring = R.SharedRing.create(cfg.run.loop.ring_capacity, 256)  # the body adds the fault's black box
        svc = _Service(env=LoopEnv(cfg=cfg, opts=opts, rig=rig, ring=io.ring, proc=None, policy=policy,
                                   period_ns=period_ns),
                       name=name, notes=notes, watchdog=watchdog, arena=rig_arena,
                       arena_mark=rig_arena.used if rig_arena is not None else 0)
        parts = CycleParts.build(cfg, io.ring, rig, rig_arena, name, opts)
        path = _recording_path(cfg, opts, name)
        svc, path = _start_io_process(svc, io, parts, path)
        return _serve_cycles(svc, io, parts, path)
    finally:
        rig.close()
        _close(io)


def _checked(cfg: LoadedConfig, opts: RunOptions) -> tuple[LoadedConfig, str]:
    """The configuration at ``opts.rate_hz`` and the law's registered name; UsageError on a bad option."""
    if opts.rate_hz is not None:
        cfg = with_rate(cfg, opts.rate_hz)
    if opts.duration_s is not None and not opts.duration_s > 0:
        raise UsageError(option="duration_s", value=opts.duration_s, rule="must be > 0 s")
    run_cfg = cfg.run
    name = canonical(opts.controller or run_cfg.controller)  # a registered law's name (config.laws)
    cycles = opts.cycles
    if cycles is not None and not cycles >= 1:
        raise UsageError(option="cycles", value=cycles, rule="must be ≥ 1 (None: until a stop)")
    if cycles != 1 and not opts.wait_for_start:
        raise UsageError(option="cycles", value=cycles, rule="needs wait_for_start (each cycle waits for a remote start)")
    if opts.wait_for_start and not (run_cfg.telemetry.enabled and run_cfg.telemetry.commands_enabled):
        raise UsageError(option="wait_for_start", value=True,
                         rule="needs telemetry.enabled and telemetry.commands_enabled (remote start)")
    return cfg, name


def _overrun_policy(cfg: LoadedConfig, rig: Rig, watchdog: Watchdog) -> tuple[OverrunPolicy, list[str]]:
    """The overrun policy the rig allows (hardware-paced on a hardware clock only) and the notes saying so."""
    policy = cfg.run.loop.overrun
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
    return policy, notes


def _recording_path(cfg: LoadedConfig, opts: RunOptions, name: str) -> Path | None:
    """The MCAP file of the run (its parent made), or None when not recording; UsageError on a directory."""
    if not (opts.record and cfg.run.recording.enabled):
        return None
    path = Path(opts.out_path) if opts.out_path is not None else default_out_path(cfg, name)
    if path.exists() and path.is_dir():
        raise UsageError(option="out_path", value=str(path), rule="is a directory")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


@dataclass
class _IoHandles:
    """The ring and the I/O process (with its pipe) once they exist: what the run closes at the end."""

    ring: R.SharedRing | None = None
    proc: Any = None
    conn: Any = None


@dataclass(frozen=True)
class _Service:
    """What every cycle of a run shares, beside the loop's own :class:`LoopEnv`."""

    env: LoopEnv
    name: str
    notes: list[str]
    watchdog: Watchdog
    arena: Any
    arena_mark: int
    #: the recording named by the options (a session's files are named after it: <stem>-c001.mcap, ...)
    base: Path | None = None
    t0_wall_ns: int = 0
    telemetry: dict[str, Any] | None = None


def _telemetry_args(cfg: LoadedConfig, opts: RunOptions) -> dict[str, Any] | None:
    """The I/O process's telemetry settings (None: telemetry off); the Zenoh config checked first."""
    tel = cfg.run.telemetry
    if tel.enabled or opts.zenoh_config is not None:  # a bad --zenoh-config is an error, never "telemetry off"
        check_zenoh(opts.zenoh_config, opts.zenoh_overrides, commands=tel.enabled and tel.commands_enabled)
    if not tel.enabled:
        return None
    return {"rig_name": tel.rig_name or cfg.rig.name, "batch_ms": tel.batch_ms,
            "status_hz": tel.status_hz, "commands_enabled": tel.commands_enabled,
            "zenoh_config": opts.zenoh_config, "zenoh_overrides": opts.zenoh_overrides}


def _start_io_process(svc: _Service, io: _IoHandles, parts: CycleParts,
                      path: Path | None) -> tuple[_Service, Path | None]:
    """Start the I/O process on the first cycle's file and wait until it is ready; tell ``on_start``."""
    env, opts = svc.env, svc.env.opts
    cfg, ring = env.cfg, io.ring
    assert ring is not None
    base = path
    if opts.session and path is not None:
        path = free_cycle_path(path, 1)
    telemetry = _telemetry_args(cfg, opts)
    loop = cfg.run.loop
    loop_cpu = loop.cpu if loop.cpu is not None else max(os.sched_getaffinity(0))
    t0_wall = time.time_ns()
    resolved, run_extra = run_metadata(cfg, svc.name, FixedRateDriverClock.name, rate_hz=1e9 / env.period_ns,
                                       overrun=env.policy.value, command="run", start_time_ns=t0_wall,
                                       wait_for_start=opts.wait_for_start)
    rec = cfg.run.recording
    args = IoArgs(spec=ring.spec, out_path=str(path) if path else None, t0_wall_ns=t0_wall,
                  compression=rec.compression.value, chunk_size=rec.chunk_size_bytes, zstd_level=rec.zstd_level,
                  config=resolved, phase_names=parts.body.seqn.names, run_extra=run_extra,
                  telemetry=telemetry, cpus=other_cpus(loop_cpu) if opts.rt else None, parent_pid=os.getpid())
    io.proc, io.conn = start_io(args, opts.start_method)
    ready = wait_ready(io.conn, io.proc, path)
    if opts.on_start is not None:
        opts.on_start({"out": str(path) if path else None, "telemetry": ready.get("telemetry"),
                       "rate_hz": 1e9 / env.period_ns})
    env = LoopEnv(cfg=env.cfg, opts=opts, rig=env.rig, ring=ring, proc=io.proc, policy=env.policy,
                  period_ns=env.period_ns)
    return _Service(env=env, name=svc.name, notes=svc.notes, watchdog=svc.watchdog, arena=svc.arena,
                    arena_mark=svc.arena_mark, base=base, t0_wall_ns=t0_wall, telemetry=ready["telemetry"]), path


def _serve_cycles(svc: _Service, io: _IoHandles, parts: CycleParts, path: Path | None) -> RunSummary:
    """Run cycle after cycle (one, outside a session) until the last; its summary."""
    env, opts = svc.env, svc.env.opts
    ring = env.ring
    index = 1
    while True:
        final, more = _one_cycle(svc, io, parts, path, index)
        if opts.on_cycle is not None and opts.session:
            opts.on_cycle(final)
        if not more:
            return final
        # the next cycle: a fresh body (controller, phases, supervisor) on the same rig, ring and I/O process
        hdr = ring.hdr
        hdr[R.T0_WALL_NS] = 0
        hdr[R.STOP_REQ] = 0
        hdr[R.STOP_ACK] = 0
        hdr[R.LOOP_DONE] = 0  # last: the I/O process waits for it before it drains the next cycle
        env.rig.backend.begin_cycle()  # the new clock starts at t_ns = 0 (the sim rig: a fresh embryo)
        if svc.arena is not None:
            svc.arena.used = svc.arena_mark  # the old body's containers are given up: reuse their floats
        parts = CycleParts.build(env.cfg, ring, env.rig, svc.arena, svc.name, opts)
        path = _next_path(svc, index)
        index += 1


def _next_path(svc: _Service, index: int) -> Path | None:
    """The file of the cycle after ``index`` (None when not recording)."""
    return free_cycle_path(svc.base, index + 1) if svc.base is not None else None


def _one_cycle(svc: _Service, io: _IoHandles, parts: CycleParts, path: Path | None,
               index: int) -> tuple[RunSummary, bool]:
    """Run cycle ``index`` and hand its summary to the I/O process; the final summary and whether another follows."""
    env, opts = svc.env, svc.env.opts
    cfg, ring, rig = env.cfg, env.ring, env.rig
    head0 = ring.written
    run_obj, report, commands = run_cycle(env, parts, head0)
    core = run_obj.summary(controller=svc.name, scenario=cfg.run.scenario.name, rig=cfg.rig.name,
                           samples_recorded=ring.written - head0, out=str(path) if path else None)
    t0_run = int(ring.hdr[R.T0_WALL_NS]) or svc.t0_wall_ns  # 0: the clock never ticked
    fault = core.fault
    wd = svc.watchdog
    report = report.model_copy(update={
        "backend": cfg.rig.backend.value, "start_time_ns": t0_run, "cycle": index,
        "notes": svc.notes + rig.backend.notes(),  # e.g. a cleared watchdog expiration, a fault's hint
        "telemetry": TelemetryReport.model_validate(svc.telemetry),
        "watchdog": wd.policy.value, "missed_deadlines_max": wd.missed_deadlines_max,
        "advice": watchdog_advice(fault.check, policy=wd.policy.value, limit=fault.limit, rate_hz=report.rate_hz,
                                  missed_share=report.timing.running_missed_share,
                                  max_in_row=report.timing.max_consecutive_missed) if fault is not None else None})
    more = (opts.session and (opts.cycles is None or index < opts.cycles) and not run_obj.interrupted
            and not commands.session_end and commands.io_dead is None and not ring.hdr[R.IO_ERROR])
    nxt = _next_path(svc, index) if more else None
    final = finish(core.model_copy(update={"realtime": report}), ring, io.proc, io.conn,
                   next_cycle={"index": index + 1, "out_path": str(nxt) if nxt else None} if more else None)
    rt_final = final.realtime
    assert rt_final is not None  # finish keeps the report
    if not rt_final.recording_complete and (rt_final.io_dead or rt_final.io_error):
        end_io(io.proc, wait_s=1.0)  # a stopped or dead I/O process: nothing more will reach the file
        final = final.with_realtime(samples_kept=count_kept(str(path) if path else None))
        more = False
    return final, more


def _close(io: _IoHandles) -> None:
    """Let the I/O process close the file (also when interrupted before or during the clock), end it, free the ring."""
    ring, proc, conn = io.ring, io.proc, io.conn
    if ring is not None and proc is not None and not ring.hdr[R.LOOP_DONE]:
        # interrupted before or during the clock: let the I/O process close the file
        ring.hdr[R.LOOP_DONE] = 1
        try:
            conn.send({"summary": None, "aborted": True})
        except OSError:
            pass  # I/O process already gone
    if proc is not None:
        end_io(proc)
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

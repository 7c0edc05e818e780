"""``puncture-rt run`` (the fixed-rate real-time loop) and ``puncture-rt latency-test``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from puncture_rt.cli._common import (controller_option, check_duration, check_output, check_rate, err_console, handled, out_console,
                                     print_json, unique_path)
from puncture_rt.cli.simulate_cmd import print_metrics_table, print_outcome, print_session
from puncture_rt.config.loading import EMBEDDED, LoadedConfig, resolve
from puncture_rt.core.errors import UsageError
from puncture_rt.run.summary import RtStep, RunSummary, TimingReport

ConfigArg = Annotated[Path | None, typer.Argument(help="Run configuration (default: embedded paper cosine run).")]
ControllerOpt = Annotated[str | None, controller_option("Override the controller (a registered law).")]
RigOpt = Annotated[Path | None, typer.Option("--rig", help="Rig file (default: the run file's, else embedded sim).")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Override a run field: key.path=value (repeatable).")]
RateOpt = Annotated[float | None, typer.Option("--rate", help="Loop rate, 100 … 100000 Hz (default 1/gains.dt_s; sets gains.dt_s).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")]
RequireOpt = Annotated[bool, typer.Option("--require-rt", help="Refuse to start unless every real-time step succeeds.")]
NoRtOpt = Annotated[bool, typer.Option("--no-rt", help="Skip the real-time setup (affinity, SCHED_FIFO, mlockall, gc).")]


def _us(v: object) -> str:
    return f"{v:8.2f}" if isinstance(v, float | int) else f"{'-':>8s}"


def _print_timing(t: TimingReport) -> None:
    out_console.print(f"lateness µs: p50 {_us(t.lateness_p50_us)}  p99 {_us(t.lateness_p99_us)}  "
                      f"p99.9 {_us(t.lateness_p999_us)}  max {_us(t.lateness_max_us)}")
    out_console.print(f"ticks {t.ticks}  missed periods {t.missed_periods} (longest run {t.max_consecutive_missed})  "
                      f"late ticks {t.late_ticks}")


def _print_rt(report: list[RtStep]) -> None:
    for r in report:
        out_console.print(f"rt {r.step:10s} {'ok' if r.ok else 'refused':7s} {r.detail}",
                          style=None if r.ok else "yellow")


def _print_run(s: RunSummary) -> None:
    rt = s.realtime
    rate = f"{rt.rate_hz:.0f} Hz ({rt.overrun})  " if rt is not None else ""
    out_console.print(f"controller {s.controller}  scenario {s.scenario}  rig {s.rig}  {rate}"
                      f"final state {s.final_state}" + (f"  ({s.stop_reason})" if s.stop_reason else ""))
    print_outcome(s)
    if rt is not None and rt.advice:
        out_console.print(f"next: {rt.advice}", style="yellow", soft_wrap=True)
    print_metrics_table(s)
    print_session(s.session)
    if s.remote_commands:
        out_console.print(f"remote commands accepted {s.remote_commands}")
    if rt is not None:
        _print_timing(rt.timing)
        out_console.print(f"watchdog {rt.watchdog}: trips after {rt.missed_deadlines_max} consecutive missed periods")
        for name, p in rt.measured_parts().items():  # parts never stamped are not printed as 0 µs
            out_console.print(f"  {name:8s} mean {_us(p.mean_us)} µs  median {_us(p.median_us)} µs  "
                              f"max {_us(p.max_us)} µs")
        out_console.print(f"samples {rt.ring.samples_written}  drops {rt.ring.sample_drops}  "
                          f"recording complete {rt.recording_complete}")
        tel = rt.telemetry
        if tel is not None and tel.enabled and not tel.ok:
            out_console.print(f"telemetry off: {tel.error}", style="yellow")
        for note in rt.notes:
            out_console.print(f"note: {note}")
        _print_rt(rt.rt_setup)
    if s.out and recording_lost(s) is None:
        out_console.print(f"recorded to {s.out}")


#: Exit code of a run whose recording was lost part-way (I/O process died, disk full).
EXIT_RECORDING_LOST = 5


def _with_session(s: RunSummary) -> RunSummary:
    """The run's per-embryo summary, read back from its complete recording (replay.metrics: the same
    function on the same samples as ``replay metrics``); the run as it was when there is none."""
    if not s.out or recording_lost(s) is not None or not Path(s.out).is_file():
        return s
    from puncture_rt.replay.metrics import recording_session

    return s.with_session(recording_session(s.out))


def recording_lost(s: RunSummary) -> str | None:
    """Why the recording of a run is incomplete (the I/O process or its disk failed), or None."""
    rt = s.realtime
    if rt is None:
        return None
    for why in (rt.recording_error, rt.io_dead, rt.io_error):
        if why:
            return str(why)
    return None


def run_exit_code(s: RunSummary) -> int:
    """The exit code of a finished ``run``: 5 if its recording was lost, else 4 if it ended in a fault, else 0.

    A lost recording comes first: when both happened (a stopped I/O process while a loaded host
    made the rig fault before the loop saw the stale heartbeat), the file does not hold the run,
    nor the fault's black box, and the exit code must not depend on which came first. The FAULT
    line is printed either way.
    """
    if recording_lost(s) is not None:
        return EXIT_RECORDING_LOST
    return 4 if s.ended_in_fault else 0


def _print_lost(s: RunSummary, why: str) -> None:
    rt = s.realtime
    assert rt is not None
    kept = rt.samples_kept
    err_console.print(f"[bold red]error:[/] recording incomplete: {escape(why)}; "
                      f"{kept if kept is not None else 'no'} of {rt.samples_emitted} samples kept in "
                      f"{escape(str(s.out))} ({rt.ring.samples_read} taken by the I/O process)", soft_wrap=True)


# why: a typer command takes one parameter per CLI option
def run_cmd(
    config: ConfigArg = None,
    rig: RigOpt = None,
    controller: ControllerOpt = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Run length, s (default: the scenario's).")] = None,
    rate: RateOpt = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="MCAP file (default: timestamped under runs/).")] = None,
    set_: SetOpt = None,
    zenoh_config: Annotated[Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config for telemetry.")] = None,
    json_out: JsonOpt = False,
    require_rt: RequireOpt = False,
    no_rt: NoRtOpt = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing --out file (never an input).")] = False,
    wait_for_start: Annotated[bool, typer.Option(
        "--wait-for-start", help="Serve arm/start/stop cycles, one per embryo, each to its own file "
                                 "(<out>-c001.mcap, ...): stay up ARMED for a remote start; after a fault wait "
                                 "for a remote recover (needs telemetry.commands_enabled).")] = False,
    cycles: Annotated[int | None, typer.Option(
        "--cycles", help="With --wait-for-start: stop after this many cycles (default: until Ctrl-C, SIGTERM "
                         "or a remote stop while armed).")] = None,
) -> None:
    """Run the scenario in real time (fixed-rate clock) on the rig, recording every sample.

    SIGINT/SIGTERM stop it in order (stop ramp, finalized file). Exit code 4 after a fault.
    With --wait-for-start the service serves cycles, one per embryo: it stays up ARMED
    until a remote operator sends "start" ("puncture-rt cmd start --rig NAME"), runs the
    scenario to its own file, and arms again for the next; after a fault it waits for
    "recover". A remote "stop" while running ends that cycle; Ctrl-C, SIGTERM or a
    "stop" while armed end the session. --json prints one summary line per cycle.

    Exit code 5 when the recording was lost, even after a fault.
    """
    from puncture_rt.service.realtime import run

    with handled():
        check_duration(duration)
        check_rate(rate)
        if require_rt and no_rt:
            raise UsageError(option="--no-rt", value=True, rule="cannot be combined with --require-rt")
        if cycles is not None and (cycles < 1 or not wait_for_start):
            raise UsageError(option="--cycles", value=cycles, rule="needs --wait-for-start and must be ≥ 1")
        cfg = resolve(config, rig_path=rig, overrides=list(set_ or []))
        inputs = [config, None if cfg.rig_source == EMBEDDED else cfg.rig_source, zenoh_config]
        if out is not None:
            check_output(out, option="--out", force=force, inputs=inputs)
        elif cfg.run.recording.enabled:
            from puncture_rt.service.realtime import default_out_path

            out = unique_path(default_out_path(cfg, (controller or cfg.run.controller)))
            check_output(out, option="recording.out_dir", force=False, inputs=inputs)
        started = _on_start(cfg, wait_for_start=wait_for_start, json_out=json_out)
        cycle_done = _on_cycle(json_out=json_out)
        summary = run(cfg, controller=controller, duration_s=duration, rate_hz=rate, out_path=out,
                      rt=not no_rt, require_rt=require_rt,
                      zenoh_config=str(zenoh_config) if zenoh_config is not None else None, on_start=started,
                      wait_for_start=wait_for_start, cycles=cycles if wait_for_start else 1,
                      on_cycle=cycle_done)
        if not wait_for_start:  # a session printed each cycle as it ended
            summary = _with_session(summary)
            if json_out:
                print_json(summary.to_dict())
            else:
                _print_run(summary)
        lost = recording_lost(summary)
        if lost is not None:
            _print_lost(summary, lost)
        code = run_exit_code(summary)
        if code:
            raise typer.Exit(code)


def latency_test_cmd(
    rate: Annotated[float, typer.Option("--rate", help="Loop rate, Hz.")] = 10_000.0,
    duration: Annotated[float, typer.Option("--duration", help="Length, s.")] = 10.0,
    busy_wait_us: Annotated[float, typer.Option("--busy-wait-us", help="Spin before each deadline, µs.")] = 150.0,
    json_out: JsonOpt = False,
    require_rt: RequireOpt = False,
    no_rt: NoRtOpt = False,
) -> None:
    """Measure the timing this machine holds: the fixed-rate clock with an empty body."""
    from puncture_rt.service.latency import latency_test

    with handled():
        check_rate(rate)
        check_duration(duration)
        if not (0.0 <= busy_wait_us <= 10_000.0):
            raise UsageError(option="--busy-wait-us", value=busy_wait_us, rule="must be 0 … 10000 µs")
        if require_rt and no_rt:
            raise UsageError(option="--no-rt", value=True, rule="cannot be combined with --require-rt")
        res = latency_test(rate, duration, busy_wait_ns=round(busy_wait_us * 1e3), rt=not no_rt,
                           require_rt=require_rt)
        if json_out:
            print_json(res.to_dict())
        else:
            out_console.print(f"{res.rate_hz:.0f} Hz for {res.duration_s:.1f} s")
            _print_timing(res.timing)
            _print_rt(res.rt_setup)
            out_console.print(f"verdict: {res.verdict.upper()} at {res.rate_hz:.0f} Hz: {res.why}",
                              style="bold green" if res.verdict == "pass" else "bold red", soft_wrap=True)


def _on_start(cfg: LoadedConfig, *, wait_for_start: bool, json_out: bool) -> Callable[[dict[str, Any]], None]:
    """The line ``run`` prints once everything is open (none with --json)."""
    def started(info: dict[str, Any]) -> None:
        if not json_out:
            what = "armed, waiting for a remote start" if wait_for_start else "running"
            tel = info.get("telemetry") or {}
            where = (f", rig {cfg.run.telemetry.rig_name or cfg.rig.name} on {', '.join(tel['endpoints'])}"
                     if tel.get("ok") and tel.get("endpoints") else "")
            err_console.print(f"{what} at {info['rate_hz']:.0f} Hz, recording to {info['out']}{where} "
                              "(Ctrl-C stops in order) ...")

    return started


def _on_cycle(*, json_out: bool) -> Callable[[RunSummary], None]:
    """What a session prints when a cycle ends: its summary line (--json) or its table."""
    def cycle_done(s: RunSummary) -> None:
        s = _with_session(s)
        if json_out:
            print_json(s.to_dict(), indent=None)
        else:
            cyc = s.realtime.cycle if s.realtime is not None else 1
            out_console.rule(f"cycle {cyc}")
            _print_run(s)

    return cycle_done

"""``puncture-rt cmd arm|start|stop|recover``, ``rigs``, ``echo``, ``hz``: a live rig from the command line.

Modelled on ``ros2 lifecycle set``, ``ros2 node list`` and ``ros2 topic echo|hz``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from puncture_rt.cli._common import HELP_MARKUP, check_duration, err_console, handled, out_console, print_json

RigReq = Annotated[str, typer.Option("--rig", help="Rig name (see `puncture-rt rigs`).")]
RigOpt = Annotated[str | None, typer.Option("--rig", help="Rig name (default: the first rig seen).")]
ZenohOpt = Annotated[Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config (endpoints, TLS, credentials).")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON.")]
TimeoutOpt = Annotated[float, typer.Option("--timeout", help="Wait this long for the rig's answer, s.")]
DurationOpt = Annotated[float | None, typer.Option("--duration", help="Stop after this long, s.")]

app = typer.Typer(help="Send a lifecycle command to a live rig and print its answer (accepted, or refused "
                       "with the reason).", no_args_is_help=True, rich_markup_mode=HELP_MARKUP)


#: how long `hz --duration` waits for a first message beyond its window, s
HZ_WAIT_S = 10.0


def waiting_for_rig(rig: str | None) -> None:
    """Tell the user that a command waits for a local rig to appear (stderr)."""
    who = f"rig {rig!r}" if rig else "a rig"
    err_console.print(f"waiting for {who} on this host (start `puncture-rt run`; Ctrl-C gives up) ...")


def send(command: str, rig: str, zenoh_config: Path | None, reason: str | None, timeout: float,
         json_out: bool, assignment: str | None = None) -> None:
    """Send one command and print the outcome; exit 1 unless the rig accepted it."""
    from puncture_rt.telemetry.commands import send_command
    from puncture_rt.telemetry.keys import check_rig_name
    from puncture_rt.telemetry.session import open_session

    with handled():
        check_duration(timeout, option="--timeout")
        check_rig_name(rig, option="--rig")
        session = open_session(zenoh_config, rig=rig, wait_s=min(timeout, 2.0))
        try:
            # --timeout bounds both waits: for the route to the rig (slow on a loaded host or over TLS)
            # and for its answer
            res = send_command(session, rig, command, reason=reason, sender=f"puncture-rt cmd {command}",
                               match_timeout=timeout, outcome_timeout=timeout, assignment=assignment)
        finally:
            session.close()
        if json_out:
            print_json(res.to_dict())
        elif res.accepted:
            out_console.print(res.message())
        else:
            err_console.print(f"[bold red]{res.outcome.value.replace('_', ' ')}:[/] {escape(res.message())}")
        if not res.accepted:
            raise typer.Exit(1)


def _command(name: str, what: str) -> None:
    def run(
        rig: RigReq,
        zenoh_config: ZenohOpt = None,
        reason: Annotated[str | None, typer.Option("--reason", help="Recorded with the command's events.")] = None,
        timeout: TimeoutOpt = 3.0,
        json_out: JsonOpt = False,
    ) -> None:
        send(name, rig, zenoh_config, reason, timeout, json_out)

    run.__doc__ = (f"{what} Prints 'accepted' or 'refused: <reason>'; exit 1 unless accepted "
                   "(needs an operator identity when the rig uses access control).")
    app.command(name)(run)


@app.command("set")
def set_cmd(
    assignment: Annotated[str, typer.Argument(help="gains.k1=20 (k1, k2, k3 of eq. 18; the run file's bounds).")],
    rig: RigReq,
    zenoh_config: ZenohOpt = None,
    reason: Annotated[str | None, typer.Option("--reason", help="Recorded with the command's events.")] = None,
    timeout: TimeoutOpt = 3.0,
    json_out: JsonOpt = False,
) -> None:
    """Change a gain live, between two ticks (validated by the run file's schema, recorded with old and new).

    Prints 'accepted' or 'refused: <reason>'; exit 1 unless accepted (needs an operator identity).
    """
    send("set", rig, zenoh_config, reason, timeout, json_out, assignment=assignment)


_command("arm", "Arm the rig (configured → armed).")
_command("start", "Start the armed rig's scenario (armed → running).")
_command("stop", "Stop the rig in order (stop ramp, finalized recording).")
_command("recover", "Leave the fault state after a fault (fault → configured).")


def rigs_cmd(
    zenoh_config: ZenohOpt = None,
    timeout: TimeoutOpt = 1.0,
    json_out: JsonOpt = False,
) -> None:
    """List the live rigs (Zenoh liveliness tokens): name, state, controller, endpoint, since when."""
    from puncture_rt.telemetry.rigs import list_rigs
    from puncture_rt.telemetry.session import open_session

    with handled():
        check_duration(timeout, option="--timeout")
        session = open_session(zenoh_config, wait_s=0.0)
        try:
            found = list_rigs(session, timeout_s=timeout)
        finally:
            session.close()
        if json_out:
            print_json([r.to_dict() for r in found])
            return
        if not found:
            out_console.print("no live rig (none on this host, or none reachable with this Zenoh config)")
            return
        table = Table("rig", "state", "controller", "source", "endpoint", "since (UTC)", box=None)
        for r in found:
            table.add_row(r.rig, r.state or "?", r.controller or "?", r.source or "?",
                          ", ".join(r.endpoints) or "?", r.since_iso or "?")
        out_console.print(table)


def echo_cmd(
    topic: Annotated[str, typer.Argument(help="status, events or samples.")],
    rig: RigOpt = None,
    zenoh_config: ZenohOpt = None,
    duration: DurationOpt = None,
    full: Annotated[bool, typer.Option("--full", help="samples: every record of each batch, not the last.")] = False,
) -> None:
    """Print a rig's messages of one topic as JSON lines, history first (like `ros2 topic echo`)."""
    from puncture_rt.core.errors import UsageError
    from puncture_rt.telemetry.keys import check_rig_name
    from puncture_rt.telemetry.monitor import run_monitor

    kinds = {"status": "status", "events": "event", "samples": "samples"}
    with handled():
        if topic not in kinds:
            raise UsageError(option="TOPIC", value=topic, rule="must be status, events or samples")
        check_duration(duration)
        if rig is not None:
            check_rig_name(rig, option="--rig")
        try:
            run_monitor(rig, zenoh_config, json_output=True, full_samples=full, duration_s=duration,
                        topics=(kinds[topic],), on_wait=lambda: waiting_for_rig(rig))
        except KeyboardInterrupt:
            pass


def hz_cmd(
    rig: RigOpt = None,
    zenoh_config: ZenohOpt = None,
    duration: DurationOpt = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the final rates as JSON.")] = False,
) -> None:
    """Print the rate of each topic of a rig every second (like `ros2 topic hz`); samples also in samples/s.

    With --duration, the window starts at the first message.
    """
    from puncture_rt.telemetry.keys import check_rig_name
    from puncture_rt.telemetry.rate import RateMeter
    from puncture_rt.telemetry.session import open_session
    from puncture_rt.telemetry.subscriber import TelemetrySubscriber

    with handled():
        check_duration(duration)
        if rig is not None:
            check_rig_name(rig, option="--rig")
        meter = RateMeter()
        session = open_session(zenoh_config, rig=rig, wait_s=duration, on_wait=lambda: waiting_for_rig(rig))
        # --duration is the measuring window, counted from the first message (as `ros2 topic hz`
        # starts at its first): a subscriber takes a moment to match, longer on a busy host;
        # without any message the command gives up HZ_WAIT_S after the window would have ended
        give_up = None if duration is None else time.monotonic() + duration + HZ_WAIT_S
        try:
            with TelemetrySubscriber(session, rig, on_message=meter, history=False):
                t0 = time.monotonic()
                try:
                    while True:
                        now = time.monotonic()
                        first = meter.first_arrival
                        end = give_up if first is None or duration is None else first + duration
                        if end is not None and now >= end:
                            break
                        time.sleep(1.0 if end is None else max(0.0, min(1.0, end - now)))
                        rates = meter.rates()
                        if not rates:  # say so: an empty screen reads as a hang
                            who = f"rig {rig!r}" if rig else "any rig"
                            err_console.print(f"no message from {who} yet ({time.monotonic() - t0:.0f} s)")
                        elif not json_out:
                            for r in rates:
                                out_console.print(r.line())
                except KeyboardInterrupt:
                    pass
        finally:
            session.close()
        if json_out:
            print_json([r.to_dict() for r in meter.rates()])

"""``puncture-rt monitor``, ``stop`` and ``foxglove``: the remote operator's side of Zenoh telemetry.

``cmd``, ``rigs``, ``echo`` and ``hz`` are in :mod:`puncture_rt.cli.remote_cmd`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from puncture_rt.cli._common import check_duration, handled, print_json
from puncture_rt.cli.remote_cmd import waiting_for_rig
from puncture_rt.config.numbers import check_number

RigOpt = Annotated[str | None, typer.Option("--rig", help="Rig name (default: the first rig seen).")]
ZenohOpt = Annotated[Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config (endpoints, TLS, credentials).")]


def monitor_cmd(
    rig: RigOpt = None,
    zenoh_config: ZenohOpt = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Stop after this long, s.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the stream as JSON lines instead of the live view.")] = False,
    full: Annotated[bool, typer.Option("--full", help="With --json: every record of each batch.")] = False,
) -> None:
    """Live view of a rig's telemetry: force, position, references, errors, timing, state, events."""
    from puncture_rt.telemetry.keys import check_rig_name
    from puncture_rt.telemetry.monitor import run_monitor

    with handled():
        check_duration(duration)
        if rig is not None:
            check_rig_name(rig, option="--rig")
        try:
            run_monitor(rig, zenoh_config, json_output=json_out, full_samples=full, duration_s=duration,
                        on_wait=lambda: waiting_for_rig(rig))
        except KeyboardInterrupt:
            pass


def stop_cmd(
    rig: Annotated[str, typer.Option("--rig", help="Rig to stop.")],
    zenoh_config: ZenohOpt = None,
    reason: Annotated[str | None, typer.Option("--reason", help="Recorded with the stop event.")] = None,
    timeout: Annotated[float, typer.Option("--timeout", help="Wait this long for the rig's answer, s.")] = 3.0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the outcome as JSON.")] = False,
) -> None:
    """Stop a rig: the same as `puncture-rt cmd stop`."""
    from puncture_rt.cli.remote_cmd import send

    send("stop", rig, zenoh_config, reason, timeout, json_out)


def foxglove_cmd(
    rig: RigOpt = None,
    zenoh_config: ZenohOpt = None,
    host: Annotated[str, typer.Option("--host", help="WebSocket listen address.")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="WebSocket port, 0 … 65535 (0: any free port).")] = 8765,
    duration: Annotated[float | None, typer.Option("--duration", help="Stop after this long, s.")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the forwarded counts and each client's drops "
                                                          "as JSON at the end.")] = False,
) -> None:
    """Serve live Zenoh telemetry to the Foxglove app (connect to ws://HOST:PORT); one message per sample."""
    from puncture_rt.cli._foxglove_view import BridgeView
    from puncture_rt.telemetry.foxglove_bridge import BridgeOptions, run_foxglove_bridge
    from puncture_rt.telemetry.keys import check_rig_name

    with handled():
        check_duration(duration)
        check_number("--port", port, integer=True, ge=0, le=65535)
        if rig is not None:
            check_rig_name(rig, option="--rig")
        options = BridgeOptions(rig_name=rig, zenoh_config=zenoh_config, host=host, port=port, duration_s=duration)
        view = BridgeView(rig, quiet=json_out)
        try:
            with view:
                summary = run_foxglove_bridge(options, view.hooks())
        except KeyboardInterrupt:
            return
        if json_out:
            print_json(summary.as_dict())
        else:
            view.print_summary(summary)

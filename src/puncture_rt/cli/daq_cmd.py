"""``puncture-rt daq list`` and ``puncture-rt hw check RIG``: the NI-DAQmx device tools.

The commands load, call :mod:`puncture_rt.hal.nidaq_tools` and print; ``hw check`` exits 4
when a check fails (the rig is not ready for a closed loop), 3 without driver or device.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from puncture_rt.cli._common import HELP_MARKUP, check_duration, check_rate, handled, out_console, print_json, progress_bar
from puncture_rt.config.loading import load_rig
from puncture_rt.config.rig import Backend
from puncture_rt.core.errors import ConfigError

daq_app = typer.Typer(help="NI-DAQmx devices the driver sees.", no_args_is_help=True, rich_markup_mode=HELP_MARKUP)
hw_app = typer.Typer(help="Check a hardware rig before the first closed loop.", no_args_is_help=True,
                    rich_markup_mode=HELP_MARKUP)

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")]


@daq_app.command("list")
def daq_list(json_out: JsonOpt = False) -> None:
    """Devices, product type, serial, AI/AO/DO channels and hardware-timed single point (HWTSP) support."""
    from puncture_rt.hal.nidaq_tools import list_devices

    with handled():
        devices = list_devices()
        if json_out:
            print_json([d.to_dict() for d in devices])
            return
        if not devices:
            out_console.print("no NI-DAQmx devices (NI MAX shows none; a simulated device: docs/realtime.md)")
            return
        table = Table("device", "product", "serial", "AI", "AO", "DO lines", "HWTSP AI/AO", "simulated")
        for d in devices:
            table.add_row(escape(d.name), escape(d.product_type), d.serial, str(len(d.ai)), str(len(d.ao)),
                          str(len(d.do_lines)), f"{'yes' if d.hwtsp_ai else 'no'}/{'yes' if d.hwtsp_ao else 'no'}",
                          "yes" if d.simulated else "no")
        out_console.print(table)


@hw_app.command("check")
def hw_check_cmd(
    rig: Annotated[Path, typer.Argument(help="Rig file of a hardware rig (backend 'nidaq').")],
    duration: Annotated[float, typer.Option("--duration", help="Reading time, s.")] = 1.0,
    rate: Annotated[float, typer.Option("--rate", help="Loop rate, Hz (the run's).")] = 10_000.0,
    loopback: Annotated[str | None, typer.Option(
        "--loopback", help="AI channel wired to the AO (amplifier disconnected), e.g. ai7.")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Hold the safe output, read both sensors, check offsets, noise, ranges, clock, alarm and fail-safe lines.

    Prints a pass/fail table; exit code 4 when a check fails.
    """
    from puncture_rt.hal.nidaq_tools import hw_check

    with handled():
        check_duration(duration)
        check_rate(rate)
        cfg = load_rig(rig)
        if cfg.backend is Backend.SIM:
            raise ConfigError(source=rig, field="backend", rule="hw check is for a hardware rig; got 'sim'")
        n = max(1, round(duration * rate))
        with progress_bar("reading at the safe output", total=n) as update:
            res = hw_check(cfg, duration_s=duration, period_ns=round(1e9 / rate), loopback_ai=loopback,
                           progress=update)
        if json_out:
            print_json(res.to_dict())
        else:
            table = Table("check", "", "measured", "limit", title=f"hw check {escape(res.rig)} ({escape(res.device)}, "
                                                                   f"{res.duration_s:g} s at the safe output)")
            style = {"pass": "[green]pass[/]", "fail": "[red]FAIL[/]", "skip": "[dim]skip[/]"}
            for r in res.rows:
                table.add_row(escape(r.check), style[r.status], escape(r.measured), escape(r.limit))
            out_console.print(table)
            out_console.print("ready for a closed loop" if res.passed else "NOT ready: fix the failed checks first")
        if not res.passed:
            raise typer.Exit(4)

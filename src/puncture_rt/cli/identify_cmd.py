"""``puncture-rt identify``: measure the stage's G, ωn, ζ and M = 1/(G·ωn²) with an open-loop step."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from puncture_rt.cli._common import handled, out_console, print_json
from puncture_rt.config.loading import LoadedConfig, resolve
from puncture_rt.config.rig import Backend
from puncture_rt.config.numbers import check_number
from puncture_rt.core.errors import UsageError

ConfigArg = Annotated[Path | None, typer.Argument(help="Run configuration (its supervisor limits and Δt are used).")]
RigOpt = Annotated[Path | None, typer.Option("--rig", help="Rig file (default: the run file's, else embedded sim).")]


def identify_cmd(
    config: ConfigArg = None,
    rig: RigOpt = None,
    bias: Annotated[float | None, typer.Option("--bias-v", help="Voltage the step starts from, V "
                                                "(default 60 % of the amplifier maximum).")] = None,
    step: Annotated[float, typer.Option("--step-v", help="Step size, V.")] = 5.0,
    json_out: Annotated[bool, typer.Option("--json", help="Print the estimate as JSON.")] = False,
) -> None:
    """Open-loop step out of contact, under the supervisor: static gain G, resonance, damping, M.

    On a real rig, move the needle away from the sample first: the stage travels about
    G·(bias + step) µm. On the simulated rig the contact surface is moved out of reach.
    Exit code 4 if a supervisor check trips or contact is seen.
    """
    from puncture_rt.apps.tuning.identify import identify, out_of_contact, voltage_problem

    with handled():
        check_number("--step-v", step, gt=0.0, le=1e4, unit="V")
        check_number("--bias-v", bias, ge=-1e4, le=1e4, unit="V")  # the rig's range is checked once it is loaded
        cfg = resolve(config, rig_path=rig)
        if cfg.rig.backend is Backend.SIM:
            cfg = LoadedConfig(run=cfg.run, rig=out_of_contact(cfg.rig), run_source=cfg.run_source,
                               rig_source=cfg.rig_source)
        why = voltage_problem(cfg, bias, step)
        if why is not None:
            raise UsageError(option="--bias-v" if bias is not None else "--step-v",
                             value=bias if bias is not None else step, rule=why)
        res = identify(cfg, bias_V=bias, step_V=step)
        d = res.to_dict()
        truth = cfg.rig.sim.stage if cfg.rig.sim is not None and cfg.rig.backend is Backend.SIM else None
        if truth is not None:
            import math

            w = 2 * math.pi * truth.resonance_hz
            d["rig_file"] = {"static_gain_um_per_V": truth.static_gain_um_per_V, "resonance_hz": truth.resonance_hz,
                             "damping_ratio": truth.damping_ratio, "M": 1.0 / (truth.static_gain_um_per_V * w * w)}
        if json_out:
            print_json(d)
            return
        out_console.print(f"rig {res.rig} ({cfg.rig_source}): step {res.step_V:g} V from {res.bias_V:g} V, "
                          f"{res.extrema_used} ring-down half cycles")
        rows = (("static gain G", "static_gain_um_per_V", "µm/V", "{:.4g}"),
                ("resonance fn", "resonance_hz", "Hz", "{:.2f}"),
                ("damping ζ", "damping_ratio", "", "{:.4f}"),
                ("M = 1/(G·ωn²)", "M", "V·s²/µm", "{:.4g}"))
        out_console.print(f"{'':16s} {'measured':>12s}" + (f" {'rig file':>12s}" if truth else ""))
        for label, key, unit, fmt in rows:
            line = f"{label:16s} {fmt.format(d[key]):>12s}"
            if truth:
                line += f" {fmt.format(d['rig_file'][key]):>12s}"  # type: ignore[index]
            out_console.print(f"{line}  {unit}")

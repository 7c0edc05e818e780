"""``puncture-rt analyze``: steady-state predictions (eqs. 5–7)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from puncture_rt.analysis.steady_state import steady_state
from puncture_rt.cli._common import HELP_MARKUP, handled, out_console, print_json
from puncture_rt.config.loading import load_run
from puncture_rt.config.scenario import Constant, Step
from puncture_rt.core.errors import ConfigError, UsageError

app = typer.Typer(help="Offline analysis of a configuration.", no_args_is_help=True,
                  rich_markup_mode=HELP_MARKUP)


def _final(traj: object) -> float | None:
    if isinstance(traj, Step):
        return traj.final
    if isinstance(traj, Constant):
        return traj.value
    return None


@app.command("steady-state")
def steady_state_cmd(
    config: Annotated[Path, typer.Argument(help="Run configuration file.")],
    f_d: Annotated[float | None, typer.Option("--f-d", help="Desired force, µN (default: the first phase's step/constant).")] = None,
    x_d: Annotated[float | None, typer.Option("--x-d", help="Desired position, µm (default: the first phase's).")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print as JSON.")] = False,
) -> None:
    """Predict e_ps, e_fs, k̄_e and the zero-force-error x_d (eqs. 5–7) for the config's environment."""
    with handled():
        run = load_run(config)
        if run.environment is None:
            raise ConfigError(source=config, field="environment", rule="needs an [environment] table for eqs. 5–7")
        ph = run.scenario.phases[0]
        fd = f_d if f_d is not None else _final(ph.force)
        xd = x_d if x_d is not None else _final(ph.position)
        if fd is None or xd is None:
            raise ConfigError(source=config, field="scenario.phases[0]",
                              rule="references are not constant; give --f-d and --x-d")
        for opt, v in (("--f-d", f_d), ("--x-d", x_d)):
            if v is not None and not abs(v) <= 1e6:
                raise UsageError(option=opt, value=v, rule="must be finite, |value| ≤ 1e6")
        if fd <= 0.0:
            raise ConfigError(source=config, field="f_d", rule=f"must be > 0 µN for eqs. 5–6, got {fd}")
        res = steady_state(run.impedance, run.environment, f_d_uN=fd, x_d_um=xd)
        if json_out:
            print_json(res.to_dict())
            return
        out_console.print(f"environment  k_e={run.environment.k_e:g} µN/µm^n  n={run.environment.n:g}  "
                          f"x_e={run.environment.x_e_um:g} µm")
        out_console.print(f"impedance    k_d={run.impedance.k_d:g}  k_f={run.impedance.k_f:g}")
        out_console.print(f"references   f_d={fd:g} µN  x_d={xd:g} µm")
        out_console.print(f"k̄_e          {res.k_bar_e_uN_per_um:.4g} µN/µm")
        out_console.print(f"e_ps (eq. 5) {res.e_ps_um:.4g} µm   → x = {res.x_ss_um:.4g} µm")
        out_console.print(f"e_fs (eq. 6) {res.e_fs_uN:.4g} µN   → f = {res.f_ss_uN:.4g} µN "
                          f"({res.f_ss_uN / 1000:.4g} mN)")
        out_console.print(f"x_d for e_fs = 0 (eq. 7)  {res.x_d_zero_force_error_um:.4g} µm")

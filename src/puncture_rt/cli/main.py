"""The ``puncture-rt`` command. Nothing imports this module."""

from __future__ import annotations

import typer

from puncture_rt.cli import analyze_cmd, config_cmd, daq_cmd, remote_cmd, replay_cmd, security_cmd
from puncture_rt.cli._common import HELP_MARKUP
from puncture_rt.cli.reproduce_cmd import reproduce_cmd
from puncture_rt.cli.run_cmd import latency_test_cmd, run_cmd
from puncture_rt.cli.identify_cmd import identify_cmd
from puncture_rt.cli.simulate_cmd import simulate_cmd
from puncture_rt.cli.sweep_cmd import sweep_cmd
from puncture_rt.cli.tune_cmd import tune_cmd
from puncture_rt.cli.telemetry_cmd import foxglove_cmd, monitor_cmd, stop_cmd

app = typer.Typer(
    name="puncture-rt",
    help="Real-time force/position impedance control (ARETDIC) for piezo cell puncture.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=HELP_MARKUP,
)
app.add_typer(config_cmd.app, name="config")
app.add_typer(analyze_cmd.app, name="analyze")
app.add_typer(replay_cmd.app, name="replay")
app.add_typer(remote_cmd.app, name="cmd")
app.add_typer(security_cmd.app, name="security")
app.add_typer(daq_cmd.daq_app, name="daq")
app.add_typer(daq_cmd.hw_app, name="hw")
app.command("simulate")(simulate_cmd)
app.command("run")(run_cmd)
app.command("latency-test")(latency_test_cmd)
app.command("monitor")(monitor_cmd)
app.command("stop")(stop_cmd)
app.command("rigs")(remote_cmd.rigs_cmd)
app.command("echo")(remote_cmd.echo_cmd)
app.command("hz")(remote_cmd.hz_cmd)
app.command("foxglove")(foxglove_cmd)
app.command("tune")(tune_cmd)
app.command("identify")(identify_cmd)
app.command("sweep")(sweep_cmd)
app.command("reproduce")(reproduce_cmd)


def _version(value: bool) -> None:
    if value:
        from puncture_rt import __version__  # a metadata lookup: only --version needs it

        print(__version__)
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Real-time force/position impedance control (ARETDIC) for piezo cell puncture."""


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()

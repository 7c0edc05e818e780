"""``puncture-rt security init DIR``: a throw-away TLS, users and ACL setup for trying remote commands."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from puncture_rt.cli._common import HELP_MARKUP, handled, out_console, print_json

app = typer.Typer(help="Security helpers for remote telemetry and commands.", no_args_is_help=True,
                  rich_markup_mode=HELP_MARKUP)


@app.command("init")
def init_cmd(
    directory: Annotated[Path, typer.Argument(help="New directory for the CA, certificates, users and configs.")],
    port: Annotated[int, typer.Option("--port", min=1, max=65535, help="Port the rig listens on (TLS).")] = 7447,
    json_out: Annotated[bool, typer.Option("--json", help="Print what was written as JSON.")] = False,
) -> None:
    """Make a throw-away CA, rig and client certificates, a users file, an ACL and Zenoh configs.

    For one machine: the rig listens with TLS on 127.0.0.1; `operator` may send commands,
    `viewer` may only watch. Never overwrites: DIR must be new or empty.
    """
    from puncture_rt.telemetry.security import init_security

    with handled():
        setup = init_security(directory, port=port)
        if json_out:
            print_json(setup.to_dict())
            return
        d = setup.directory
        op, view = setup.client_configs["operator"], setup.client_configs["viewer"]
        out_console.print(f"wrote {len(setup.files)} files to {d} (keys and passwords mode 600); "
                          f"the rig will listen on {setup.endpoint}")
        out_console.print("try it:")
        for line in (
            f"  puncture-rt run configs/paper-cosine.toml --zenoh-config {setup.rig_config} "
            "--set telemetry.enabled=true --set telemetry.commands_enabled=true --wait-for-start",
            f"  puncture-rt cmd start --rig sim --zenoh-config {op}      # accepted",
            f"  puncture-rt monitor --rig sim --zenoh-config {view}",
            f"  puncture-rt cmd stop --rig sim --zenoh-config {view}     # viewer: no answer, dropped by the ACL",
            f"  puncture-rt cmd stop --rig sim --zenoh-config {op}       # accepted",
        ):
            out_console.print(line, soft_wrap=True)

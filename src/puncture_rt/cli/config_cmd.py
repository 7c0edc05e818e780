"""``puncture-rt config``: validate files, print the JSON Schema."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from puncture_rt.cli._common import HELP_MARKUP, err_console, handled, out_console, print_json
from puncture_rt.config._base import read_toml
from puncture_rt.config.loading import check_run_on_rig, load_rig, load_run
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import ConfigError

app = typer.Typer(help="Validate configuration files and print their schema.", no_args_is_help=True,
                  rich_markup_mode=HELP_MARKUP)


class Kind(str, Enum):
    """Which file format."""

    RUN = "run"
    RIG = "rig"


_RIG_ONLY = frozenset(RigConfig.model_fields) - frozenset(RunConfig.model_fields)


def _kind_of(path: Path) -> Kind:
    """A rig file has a rig-only table or key (backend, channels, sensors, sim, ...)."""
    data = read_toml(path)
    return Kind.RIG if _RIG_ONLY & data.keys() else Kind.RUN


def _check_out_dir(run: RunConfig, source: Path) -> None:
    """The folder ``run`` records to without --out must be writable, as ``run`` itself checks."""
    from puncture_rt.core.output import folder_problem

    if run.recording.enabled:
        why = folder_problem(Path(run.recording.out_dir))
        if why is not None:
            raise ConfigError(source=source, field="recording.out_dir", rule=why.reason)


@app.command("check")
def check(
    files: Annotated[list[Path], typer.Argument(help="Run (configs/*.toml) or rig (hal/*.toml) files.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print results as JSON.")] = False,
) -> None:
    """Validate files; a run file's rig file is validated too. Exit 2 on the first bad file."""
    results: list[dict[str, str]] = []
    failed: ConfigError | None = None
    for f in files:
        try:
            kind = _kind_of(f)
            if kind is Kind.RIG:
                load_rig(f)
            else:
                run = load_run(f)
                check_run_on_rig(run, load_rig(run.rig_path(f), named_by=f), run_source=f)
                _check_out_dir(run, f)
            results.append({"file": str(f), "kind": kind.value, "status": "ok"})
        except ConfigError as exc:
            results.append({"file": str(f), "status": "error", "error": str(exc)})
            failed = failed or exc
    if json_out:
        print_json(results)
    else:
        for r in results:
            if r["status"] == "ok":
                out_console.print(f"ok     {r['file']} ({r['kind']})")
    if failed is not None:
        if not json_out:
            for r in results:
                if r["status"] == "error":
                    err_console.print(f"[bold red]error:[/] {escape(r['error'])}", soft_wrap=True)
        raise typer.Exit(2)


class SchemaKind(str, Enum):
    """Which document (puncture_rt.telemetry.schemas.MODELS)."""

    RUN = "run"
    RIG = "rig"
    STATUS = "status"
    EVENT = "event"
    INFO = "info"
    COMMAND = "command"
    SAMPLES_HEADER = "samples-header"
    BRIDGE_STATUS = "bridge-status"


@app.command("schema")
def schema(
    kind: Annotated[SchemaKind, typer.Option("--kind", help="run (configs/*.toml), rig (hal/*.toml) or a "
                                                            "telemetry payload.")] = SchemaKind.RUN,
    out: Annotated[Path | None, typer.Option("--out", help="Write every document into this folder (as "
                                                           "docs/schemas/) instead of printing one.")] = None,
) -> None:
    """Print the JSON Schema of run or rig files (for editor completion) or of a telemetry payload."""
    from puncture_rt.telemetry import schemas

    with handled():
        if out is not None:
            for path in schemas.write(out):
                out_console.print(f"wrote  {escape(str(path))}", soft_wrap=True)
            return
        print(schemas.text(schemas.schema_of(kind.value)), end="")


@app.command("laws")
def laws_cmd(
    json_out: Annotated[bool, typer.Option("--json", help="Print the laws as JSON.")] = False,
) -> None:
    """List the registered control laws (the package's and installed plugins'): name, source, recorded signals."""
    from puncture_rt.config import laws

    with handled():
        rows = [{"name": x.name, "summary": x.summary, "builtin": x.builtin,
                 "module": x.controller.__module__, "params": None if x.params is None else f"[controllers.{x.name}]",
                 "signals": dict(x.signals)} for x in laws.laws()]
    if json_out:
        print_json(rows)
        return
    for r in rows:
        where = "package" if r["builtin"] else f"plugin {r['module']}"
        table = f", parameters {r['params']}" if r["params"] else ", parameters [gains]"
        out_console.print(f"{r['name']:<16} {escape(str(r['summary']))} ({where}{table})", soft_wrap=True)

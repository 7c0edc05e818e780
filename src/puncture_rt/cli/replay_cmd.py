"""``puncture-rt replay``: offline info, metrics, plots and export of a recording."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from puncture_rt.cli._common import (HELP_MARKUP, check_figure, check_output, err_console, handled, out_console,
                                     print_json,
                                     progress_bar)

#: files from this size on (about 100,000 samples) get a progress bar while they are read
_BIG_BYTES = 8 << 20

app = typer.Typer(help="Inspect, measure, plot, export and re-publish MCAP recordings.", no_args_is_help=True,
                  rich_markup_mode=HELP_MARKUP)

FileArg = Annotated[Path, typer.Argument(help="An .mcap recording.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print as JSON.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Overwrite an existing output file (never the recording).")]


def _warn(result: dict[str, Any]) -> None:
    if result.get("warning"):
        err_console.print(f"[yellow]warning:[/] {escape(str(result['warning']))}", soft_wrap=True)


@contextmanager
def _reading(file: Path, what: str = "reading") -> Iterator[Callable[[int, int], None] | None]:
    """A progress bar over the bytes of a big recording (None for a small or missing file)."""
    size = file.stat().st_size if file.is_file() else 0
    if size < _BIG_BYTES:
        yield None
        return
    with progress_bar(f"{what} {file.name}", total=size) as update:
        yield update


def _figure(key: str, value: Any) -> str:
    """A figure of ``replay info`` as a user reads it: rounded, with its unit (the JSON keeps full precision)."""
    if key == "duration_s" and isinstance(value, float):
        return f"{value:.4f} s"  # 0.1 ms: a tick at 10 kHz
    if key == "rate_hz" and isinstance(value, float):
        return f"{value:.6g} Hz"
    return str(value)


@contextmanager
def _none() -> Iterator[None]:
    yield None


@app.command("info")
def info_cmd(file: FileArg, json_out: JsonOpt = False) -> None:
    """Duration, sample count, rate, gaps in seq, config summary and events."""
    from puncture_rt.replay.info import info

    with handled():
        with _reading(file) as bar:
            res = info(file, progress=bar)
        _warn(res)
        if json_out:
            print_json(res)
            return
        for key in ("path", "duration_s", "samples", "rate_hz", "first_seq", "last_seq", "missing_total",
                    "schema_version"):
            if key in res:
                out_console.print(f"{key:14s} {_figure(key, res[key])}", highlight=False)
        gaps = res.get("gaps") or []
        out_console.print(f"{'gaps':14s} {len(gaps)}" + (f"  first: {gaps[:5]}" if gaps else ""))
        for k, v in (res.get("config") or {}).items():
            out_console.print(f"{k:14s} {v}")
        events = res.get("events") or []
        out_console.print(f"events         {len(events)}")
        for ev in events[:50]:
            out_console.print(f"  t={ev.get('t_ns', 0) / 1e9:9.4f}s seq={ev.get('seq')} {ev.get('kind')} {ev.get('detail')}")


@app.command("metrics")
def metrics_cmd(file: FileArg, json_out: JsonOpt = False) -> None:
    """The simulate/run summary (force and position RMSE and MAX per phase), recomputed from the file."""
    from puncture_rt.cli.simulate_cmd import print_fault, print_identity, print_metrics
    from puncture_rt.run.summary import FaultReport
    from puncture_rt.replay.metrics import metrics

    with handled():
        with _reading(file) as bar:
            res = metrics(file, progress=bar)
        _warn(res)
        if json_out:
            print_json(res)
        else:
            print_identity(res["controller"], res["scenario"], res["rig"], res["final_state"])
            print_fault(FaultReport.model_validate(res["fault"]) if res["fault"] else None)
            print_metrics(res)


@app.command("plot")
def plot_cmd(
    file: FileArg,
    out: Annotated[Path | None, typer.Option("--out", "-o",
                                             help="PNG file to write (default: the recording's name, .png).")] = None,
    title: Annotated[str | None, typer.Option("--title", help="Figure title.")] = None,
    force: ForceOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Force and reference, force error, position and its error, and the command u (like the paper's Figs. 5 and 7).

    Phase starts, the chorion giving way and faults are marked.
    """
    from puncture_rt.replay.plot import default_out, plot

    with handled():
        out = default_out(file) if out is None else out
        check_output(out, option="--out", force=force, inputs=[file])
        check_figure(out, option="--out")
        with _reading(file) as bar:
            res = plot(file, out, title=title, progress=bar, force=force)
        _warn(res)
        if json_out:
            print_json(res)
        else:
            out_console.print(f"wrote {out}")


@app.command("export")
def export_cmd(
    file: FileArg,
    csv: Annotated[Path, typer.Option("--csv", help="CSV file to write.")],
    json_out: JsonOpt = False,
    force: ForceOpt = False,
) -> None:
    """Export every sample to CSV (one row per sample, header of field names)."""
    from puncture_rt.replay.export import export_csv

    with handled():
        check_output(csv, option="--csv", force=force, inputs=[file])
        big = file.is_file() and file.stat().st_size >= _BIG_BYTES
        with _reading(file) as bar, progress_bar(f"writing {csv.name}", total=1) if big else _none() as rows:
            res = export_csv(file, csv, read_progress=bar, write_progress=rows, force=force)
        _warn(res)
        if json_out:
            print_json(res)
        else:
            out_console.print(f"wrote {res.get('rows', '?')} rows to {csv}")


@app.command("compare")
def compare_cmd(
    file_a: Annotated[Path, typer.Argument(help="Recording A (.mcap).")],
    file_b: Annotated[Path, typer.Argument(help="Recording B (.mcap).")],
    plot: Annotated[Path | None, typer.Option("--plot", help="PNG: A and B on one figure.")] = None,
    force: ForceOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Two recordings' force and position RMSE and MAX per phase side by side (B − A in --json)."""
    from puncture_rt.cli.resim_table import print_pair
    from puncture_rt.replay.compare import compare, plot_comparison

    with handled():
        if plot is not None:
            check_output(plot, option="--plot", force=force, inputs=[file_a, file_b], create=True)
        res = compare(file_a, file_b)
        for side in (res.a, res.b):
            _warn(side)
        if plot is not None:
            plot_comparison(res, plot, force=force)
        if json_out:
            print_json({**res.to_dict(), "plot": str(plot) if plot else None})
            return
        print_pair(res.a, res.b, ("A", "B"))
        if plot is not None:
            out_console.print(f"wrote {plot}")


@app.command("publish")
def publish_cmd(
    file: FileArg,
    speed: Annotated[float, typer.Option("--speed", help="Playback speed (1 = recorded pace).")] = 1.0,
    loop: Annotated[bool, typer.Option("--loop", help="Start again at the end, until Ctrl-C.")] = False,
    rig: Annotated[str | None, typer.Option("--rig", help="Publish as this rig (default: the recorded rig name).")] = None,
    zenoh_config: Annotated[Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config.")] = None,
    json_out: JsonOpt = False,
) -> None:
    """Publish a recording on the same Zenoh keys as a live rig (for dashboards and the monitor)."""
    from puncture_rt.core.errors import UsageError
    from puncture_rt.telemetry.keys import check_rig_name
    from puncture_rt.telemetry.replay_publish import replay_publish

    with handled():
        if not 0 < speed <= 1000:
            raise UsageError(option="--speed", value=speed, rule="must be > 0 and ≤ 1000")
        if rig is not None:
            check_rig_name(rig, option="--rig")
        try:
            with progress_bar(f"publishing {file.name}", total=1) as bar:
                res = replay_publish(file, speed=speed, loop=loop, rig_name=rig, zenoh_config=zenoh_config,
                                     progress=bar)
        except KeyboardInterrupt:
            return
        _warn(res)
        if json_out:
            print_json(res)
        else:
            out_console.print(f"published {res.get('samples', '?')} samples from {file}")


@app.command("resimulate")
def resimulate_cmd(
    file: FileArg,
    controller: Annotated[str | None, typer.Option("--controller", "-c", help="Re-run with this controller.")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a run field: key.path=value.")] = None,
    rig: Annotated[Path | None, typer.Option("--rig", help="Simulated rig file (default: the recorded rig).")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="MCAP file for the re-simulation.")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="PNG: recorded and re-simulated on one figure.")] = None,
    json_out: JsonOpt = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing --out or --plot file "
                                        "(never the recording or the rig file).")] = False,
) -> None:
    """Re-run the recorded config and seed on the simulated rig (another controller, other gains)."""
    from puncture_rt.cli.resim_table import print_side_by_side
    from puncture_rt.config import laws
    from puncture_rt.core.errors import UsageError
    from puncture_rt.replay.resim import plot_both, resimulate

    with handled():
        try:
            name = laws.canonical(controller) if controller is not None else None
        except laws.LawError:
            raise UsageError(option="--controller", value=controller,
                             rule="must be one of " + ", ".join(laws.names())) from None
        inputs = [file, rig]
        check_output(out, option="--out", force=force, inputs=inputs)
        check_output(plot, option="--plot", force=force, inputs=inputs)
        check_figure(plot, option="--plot")
        res = resimulate(file, controller=name, overrides=list(set_ or []), rig_path=rig, out_path=out)
        if plot is not None:
            plot_both(res, plot, force=force, inputs=[*inputs, out])
        if json_out:
            d = res.to_dict()
            d.update({"out": str(out) if out else None, "plot": str(plot) if plot else None})
            print_json(d)
            return
        print_side_by_side(res)
        if out is not None:
            out_console.print(f"recorded the re-simulation to {out}")
        if plot is not None:
            out_console.print(f"wrote {plot}")

"""``puncture-rt reproduce``: regenerate docs/reproduction.md and its figures from lockstep runs."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from puncture_rt.cli._common import handled, out_console, print_json, progress_bar
from puncture_rt.config.numbers import WORKERS_MAX, check_number
from puncture_rt.core.errors import UsageError


def reproduce_cmd(
    root: Annotated[Path, typer.Option("--root", help="puncture-rt checkout with configs/, hal/ and docs/.")] = Path("."),
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds per result (mean ± sd), 1 … 50.")] = 3,
    only: Annotated[list[str] | None, typer.Option("--only", help="table1 | table2 | fig4 | puncture | disturbances | sessions (repeatable).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="Process-pool size (default: all cores).")] = None,
    docs: Annotated[Path | None, typer.Option("--docs", help="Output folder (default: ROOT/docs).")] = None,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the PNG figures.")] = False,
    session_s: Annotated[float, typer.Option("--session-length", help="Length of each session run, s (60 … 86400; the study's hour by default).")] = 3600.0,
    session_rigs: Annotated[list[str] | None, typer.Option("--session-rig", help="default | stiff | mtilde+50 | mtilde-50 (repeatable; default: all four).")] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:  # typer: one parameter per option
    """Run the paper's Fig. 4, Tables I–II, Figs. 8–10, the disturbance and the session studies; write the report.

    Writes docs/reproduction.md and docs/figures/*.png and refreshes the README's
    demo-result block (only when every figure is run). The session study runs every law on
    both trajectories and four rig variants for an hour each (docs/reproduction.md, *Sessions*).
    """
    from puncture_rt.apps.reproduction import ReproduceOptions, reproduce
    from puncture_rt.apps.reproduction.driver import build_jobs, docs_folder
    from puncture_rt.apps.reproduction.sessions import VARIANTS

    with handled():
        check_number("--workers", workers, integer=True, ge=1, le=WORKERS_MAX)
        check_number("--seeds", seeds, integer=True, ge=1, le=50)
        check_number("--session-length", session_s, ge=60.0, le=86_400.0)
        opts = ReproduceOptions(root=root, seeds=seeds, only=tuple(only or ()), workers=workers, docs=docs,
                                figures=not no_figures, readme=not only, session_s=session_s,
                                session_variants=tuple(session_rigs or VARIANTS))
        bad = [v for v in opts.session_variants if v not in VARIANTS]
        if bad:
            raise UsageError(option="--session-rig", value=bad[0], rule=f"unknown rig variant; one of {', '.join(VARIANTS)}")
        docs_folder(opts)  # writable, before the progress bar and the runs
        total = len(build_jobs(dataclasses.replace(opts, root=root.resolve())))
        with progress_bar("reproducing", total=total) as update:
            rep = reproduce(opts, progress=update)
        if json_out:
            print_json(rep)
            return
        out_console.print(f"{rep['runs']} runs on {rep['workers']} workers in {rep['wall_s']:.0f} s")
        for o in rep["ordering"]:
            failed = f"; failed: {', '.join(o['faulted'])}" if o["faulted"] else ""
            out_console.print(f"{o['rig']:8s} {o['trajectory']:9s} {o['gains']:6s} " + " < ".join(o["order"]) + failed)
        out_console.print(f"wrote {(docs or root / 'docs') / 'reproduction.md'} and {len(rep['figures'])} figures")

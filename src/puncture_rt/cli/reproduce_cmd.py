"""``puncture-rt reproduce``: regenerate docs/reproduction.md and its figures from lockstep runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from puncture_rt.cli._common import handled, out_console, print_json, progress_bar
from puncture_rt.config.numbers import WORKERS_MAX, check_number


def reproduce_cmd(
    root: Annotated[Path, typer.Option("--root", help="puncture-rt checkout with configs/, hal/ and docs/.")] = Path("."),
    seeds: Annotated[int, typer.Option("--seeds", help="Seeds per result (mean ± sd), 1 … 50.")] = 3,
    only: Annotated[list[str] | None, typer.Option("--only", help="table1 | table2 | fig4 | puncture (repeatable).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="Process-pool size (default: all cores).")] = None,
    docs: Annotated[Path | None, typer.Option("--docs", help="Output folder (default: ROOT/docs).")] = None,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the PNG figures.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Run the paper's Fig. 4, Tables I–II and Figs. 9–10 on the default and the stiff rig; write the report.

    Writes docs/reproduction.md and docs/figures/*.png and refreshes the README's
    demo-result block (only when every figure is run).
    """
    from puncture_rt.apps.reproduction import ReproduceOptions, reproduce
    from puncture_rt.apps.reproduction.driver import build_jobs, docs_folder

    with handled():
        check_number("--workers", workers, integer=True, ge=1, le=WORKERS_MAX)
        check_number("--seeds", seeds, integer=True, ge=1, le=50)
        opts = ReproduceOptions(root=root, seeds=seeds, only=tuple(only or ()), workers=workers, docs=docs,
                                figures=not no_figures, readme=not only)
        docs_folder(opts)  # writable, before the progress bar and the runs
        total = len(build_jobs(ReproduceOptions(root=root.resolve(), seeds=seeds, only=opts.only)))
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

"""``puncture-rt reproduce``: regenerate docs/reproduction.md and its figures from lockstep runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from puncture_rt.cli._common import handled, out_console, print_json, progress_bar


def reproduce_cmd(
    root: Annotated[Path, typer.Option("--root", help="puncture-rt checkout with configs/, hal/ and docs/.")] = Path("."),
    seeds: Annotated[int, typer.Option("--seeds", min=1, max=50, help="Seeds per result (mean ± sd).")] = 3,
    only: Annotated[list[str] | None, typer.Option("--only", help="table1 | table2 | fig4 | puncture | disturbances (repeatable).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1, help="Process-pool size (default: all cores).")] = None,
    docs: Annotated[Path | None, typer.Option("--docs", help="Output folder (default: ROOT/docs).")] = None,
    no_figures: Annotated[bool, typer.Option("--no-figures", help="Skip the PNG figures.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Run the paper's Fig. 4, Tables I–II, Figs. 8–10 and the disturbance study; write the report.

    Writes ``docs/reproduction.md`` and ``docs/figures/*.png`` and refreshes the README's
    demo-result block (only when every figure is run).
    """
    from puncture_rt.apps.reproduction import ReproduceOptions, reproduce
    from puncture_rt.apps.reproduction.driver import build_jobs

    with handled():
        opts = ReproduceOptions(root=root, seeds=seeds, only=tuple(only or ()), workers=workers, docs=docs,
                                figures=not no_figures, readme=not only)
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

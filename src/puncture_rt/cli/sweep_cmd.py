"""``puncture-rt sweep``: many lockstep runs over a grid, random draws or a Latin hypercube."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from puncture_rt.cli._common import (check_figure, check_output, err_console, handled, out_console, print_json,
                                     progress_bar)
from puncture_rt.config.numbers import WORKERS_MAX, check_number
from puncture_rt.core.errors import UsageError

if TYPE_CHECKING:  # the sweep's modules load when the command runs, not when the CLI starts
    from puncture_rt.apps.sweep.engine import SweepResult
    from puncture_rt.apps.sweep.plan import SweepPlan


def _default_out(spec: Path) -> Path:
    ext = ".parquet" if importlib.util.find_spec("pyarrow") is not None else ".csv"
    return Path(spec.stem + "-results" + ext)


# why: a typer command takes one parameter per CLI option
def sweep_cmd(
    spec: Annotated[Path, typer.Argument(help="Sweep file (TOML): run file, axes, controllers, seeds.")],
    workers: Annotated[int | None, typer.Option("--workers", "-j",
                                                help="Parallel simulations (default: CPUs).")] = None,
    address: Annotated[str | None, typer.Argument(
        metavar="[ADDRESS]", show_default=False,
        help="With --ray: the cluster to join (auto, host:6379, ray://host:10001).")] = None,
    ray: Annotated[bool, typer.Option(
        "--ray", help="Run on Ray: `--ray` alone uses RAY_ADDRESS or starts a local instance; "
                      "`--ray ADDRESS` joins that cluster.")] = False,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Results table, .parquet or .csv "
                                             "(default: <spec>-results.parquet, .csv without pyarrow).")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="Summary plot (default: the table's name, .png).")]
    = None,
    no_plot: Annotated[bool, typer.Option("--no-plot", help="Write no summary plot.")] = False,
    metric: Annotated[str, typer.Option("--metric", help="Metric the plot shows.")] = "force_rmse_uN",
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Check the sweep and print its size; run nothing.")]
    = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing results table or plot "
                                        "(never an input).")] = False,
) -> None:
    """Run a parameter sweep in lockstep: one row per run (parameters, metrics, fault, seed, version).

    The sweep file varies gains, impedance and rig keys (rig.sim.stage.resonance_hz, ...,
    and gains.M_tilde_over_M) on a grid, by random draws or a Latin hypercube, for each
    controller and seed. Runs go to a local process pool, or to Ray with --ray.
    """
    from puncture_rt.apps.sweep.engine import make_runner, run_sweep
    from puncture_rt.apps.sweep.plan import plan as make_plan
    from puncture_rt.apps.sweep.plot import plot_summary
    from puncture_rt.apps.sweep.results import write_table

    with handled():
        if address is not None and not ray:
            raise UsageError(option="ADDRESS", value=address, rule="a cluster address goes with --ray "
                             "(sweep SPEC --ray ADDRESS)")
        check_number("--workers", workers, integer=True, ge=1, le=WORKERS_MAX)
        p = make_plan(spec)
        out_path = _table_path(out if out is not None else _default_out(spec))
        _check_metric(metric)
        plot_path = None if no_plot else (plot if plot is not None else out_path.with_suffix(".png"))
        inputs = list(p.inputs)
        if not dry_run:  # before the runs: not after an hour of them
            check_output(out_path, option="--out", force=force, inputs=inputs)
            check_output(plot_path, option="--plot", force=force, inputs=inputs)
        check_figure(plot_path, option="--plot")
        n = len(p.tasks)
        if dry_run:
            _print_plan(spec, p, json_out)
            return
        runner = make_runner(workers=workers, ray=ray, address=address)
        try:
            with progress_bar(f"sweep {spec.name}", total=n) as update:
                res = run_sweep(p, runner, progress=lambda k: update(k, n))
        finally:
            runner.close()
        if res.interrupted and not res.rows:
            err_console.print("interrupted before any run finished; nothing written")
            raise typer.Exit(130)
        meta = {"spec": spec.read_text(errors="replace"), "spec_path": str(spec), "git_version": res.git_version,
                "run_file": p.run_source, "rig_file": p.rig_source}
        fmt = write_table(out_path, res.rows, meta, force=force, inputs=inputs)
        if plot_path is not None:
            plot_summary(plot_path, res.rows, list(p.spec.params), metric=metric,
                         title=f"{spec.name}: {metric}, {res.faulted}/{len(res.rows)} runs faulted",
                         force=force, inputs=[*inputs, out_path])
        _print_result(spec, res, n, out_path, plot_path, fmt, json_out)
        if res.interrupted:
            err_console.print(f"interrupted: {len(res.rows)} of {n} runs finished and written")
            raise typer.Exit(130)


def _table_path(out_path: Path) -> Path:
    """The results table's path, if its suffix is one the sweep writes (UsageError naming --out otherwise)."""
    if out_path.suffix.lower() not in (".parquet", ".csv"):
        raise UsageError(option="--out", value=str(out_path), rule="must end in .parquet or .csv")
    if out_path.suffix.lower() == ".parquet" and importlib.util.find_spec("pyarrow") is None:
        raise UsageError(option="--out", value=str(out_path),
                         rule="Parquet needs pyarrow (pip install 'puncture-rt[sweep]'); or write .csv")
    return out_path


def _check_metric(metric: str) -> None:
    numeric = ("force_rmse_uN", "force_max_uN", "position_rmse_um", "u_hf_rms_V")
    if metric not in numeric:
        raise UsageError(option="--metric", value=metric, rule=f"one of {', '.join(numeric)}")


def _print_plan(spec: Path, p: SweepPlan, json_out: bool) -> None:
    """``--dry-run``: the sweep's size, what it varies and how."""
    n = len(p.tasks)
    info = {"spec": str(spec), "runs": n, "points": len(p.points), "run_file": p.run_source,
            "rig_file": p.rig_source, "params": list(p.spec.params), "sampling": p.spec.sampling.value}
    if json_out:
        print_json(info)
    else:
        out_console.print(f"{spec}: {n} runs ({len(p.points)} points x controllers x seeds), "
                          f"{p.spec.sampling.value} over {', '.join(p.spec.params) or 'nothing'}")


def _print_result(spec: Path, res: SweepResult, n: int, out_path: Path, plot_path: Path | None, fmt: str,
                  json_out: bool) -> None:
    """The sweep's outcome: runs, engine, speed, faults, and the files written."""
    from puncture_rt.apps.sweep.results import METRIC_COLUMNS

    info_out = {"spec": str(spec), "runs": len(res.rows), "planned": n, "interrupted": res.interrupted,
                "faulted": res.faulted, "engine": res.engine,
                "workers": res.workers, "wall_s": res.wall_s, "sim_s_per_wall_s": res.sim_s_per_wall_s,
                "git_version": res.git_version, "out": str(out_path), "format": fmt,
                "plot": str(plot_path) if plot_path else None, "columns": list(res.rows[0]) if res.rows else [],
                "metric_columns": list(METRIC_COLUMNS)}
    if json_out:
        print_json(info_out)
    else:
        out_console.print(f"{len(res.rows)} runs on {res.engine} ({res.workers} CPUs) in {res.wall_s:.1f} s: "
                          f"{res.sim_s_per_wall_s:.1f} simulated s per s; {res.faulted} faulted")
        out_console.print(f"wrote {out_path} ({fmt})" + (f" and {plot_path}" if plot_path else ""))

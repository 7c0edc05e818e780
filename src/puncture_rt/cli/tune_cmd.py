"""``puncture-rt tune``: Note 4's tuning procedure as a tool (and CMA-ES after it)."""

from __future__ import annotations

import math
import shlex
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from puncture_rt.cli._common import (check_duration, controller_option, check_output, err_console, handled, out_console, print_json,
                                     progress_bar)
from puncture_rt.config.loading import EMBEDDED, LoadedConfig, resolve
from puncture_rt.config.numbers import BUDGET_MAX, SEEDS_MAX, WORKERS_MAX, check_number
from puncture_rt.config.rig import Backend
from puncture_rt.core.errors import UsageError


def _fmt(v: float) -> str:
    return f"{v:10.4g}" if math.isfinite(v) else f"{'-':>10s}"


def print_tune(res: Any) -> None:
    """Parameters and per-run metrics, before and after."""
    out_console.print(f"controller {res.controller}: {res.candidates} candidates, "
                      f"M identified {res.m_identified:.4g}, M̃ started at {res.m_tilde_start:.4g}", soft_wrap=True)
    out_console.print(f"{'parameter':18s} {'before':>12s} {'after':>12s}")
    for k in res.before:
        out_console.print(f"{k:18s} {res.before[k]:12.5g} {res.after[k]:12.5g}", soft_wrap=True)
    out_console.print(f"{'run':34s} {'':6s} {'f RMSE µN':>10s} {'f MAX µN':>10s} {'u>500Hz V':>10s}  fault")
    for label, sc in (("before", res.before_score), ("after", res.after_score)):
        for o in sc.outcomes:
            out_console.print(f"{o.rig_source[-26:]:26s} seed {o.seed:<3d} {label:6s} {_fmt(o.force_rmse_uN)} "
                              f"{_fmt(o.force_max_uN)} {_fmt(o.u_hf_rms_V)}  {o.fault or o.error or '-'}", soft_wrap=True)
    out_console.print(f"cost (worst case) before {res.before_score.cost:.4g}  stage 1 {res.stage1_score.cost:.4g}  "
                      f"after {res.after_score.cost:.4g}  ({100 * res.improvement:+.1f} %)", soft_wrap=True)


def tune_cmd(
    config: Annotated[Path, typer.Argument(help="Run configuration: scenario, starting gains and impedance.")],
    rig: Annotated[list[Path] | None, typer.Option("--rig", help="Rig file (repeatable: the worst case over all).")]
    = None,
    controller: Annotated[str | None, controller_option("Controller to tune.")]
    = None,
    budget: Annotated[int, typer.Option("--budget", help="Candidates to score in all (each on every rig and seed).")]
    = 200,
    seeds: Annotated[int, typer.Option("--seeds", help="Rig seeds 0..K-1 per candidate.")] = 1,
    duration: Annotated[float | None, typer.Option("--duration", help="Scenario seconds per candidate (default: all).")]
    = None,
    stage2: Annotated[bool, typer.Option("--stage2", help="CMA-ES after the staircases, up to the budget (needs cma).")]
    = False,
    workers: Annotated[int | None, typer.Option("--workers", help="Parallel simulations (default: CPUs).")]
    = None,
    ray: Annotated[bool, typer.Option("--ray", help="Score candidates on Ray (the cluster in RAY_ADDRESS, "
                                      "else a local instance); needs the `ray` extra.")] = False,
    chatter_weight: Annotated[float, typer.Option("--chatter-weight",
                                                  help="Cost per V of u above 500 Hz, µN/V.")] = 10.0,
    m_measured: Annotated[float | None, typer.Option("--M", help="M = 1/(G·ωn²) from `identify`, V·s²/µm "
                                                     "(needed on a real rig; the sim is identified here).")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a run field: key.path=value.")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Gains patch to write ([gains], [impedance]).")]
    = Path("tuned.toml"),
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing --out file (never an input).")]
    = False,
) -> None:
    """Tune a controller's gains by the paper's Note 4 staircases on lockstep simulations.

    Each staircase stops where the cost (force RMSE + chattering, a fault costs 1e4) gets
    worse. With several --rig files or --seeds the cost is the worst case. On a real rig
    (a non-sim backend) the staircases run through `run` with half-size steps and stop at
    the first fault. Writes a patch that a run file takes with include = ["tuned.toml"].
    """
    from puncture_rt.apps.sweep.engine import make_runner
    from puncture_rt.apps.tuning.cost import CHATTER_WEIGHT
    from puncture_rt.apps.tuning.evaluate import Evaluator, SimEvaluator
    from puncture_rt.apps.tuning.hardware import RigEvaluator
    from puncture_rt.apps.tuning.identify import Identification, identify, out_of_contact
    from puncture_rt.apps.tuning.patch import write_patch
    from puncture_rt.apps.tuning.tuner import TuneSettings, tune

    with handled():
        # every number before anything is allocated or run (the number policy, config/numbers.py)
        check_duration(duration)
        check_number("--M", m_measured, gt=0.0, le=1e3, unit="V·s²/µm")
        check_number("--budget", budget, integer=True, ge=2, le=BUDGET_MAX)
        check_number("--seeds", seeds, integer=True, ge=1, le=SEEDS_MAX)
        check_number("--workers", workers, integer=True, ge=1, le=WORKERS_MAX)
        check_number("--chatter-weight", chatter_weight, ge=0.0, le=1e6, unit="µN/V")
        overrides = list(set_ or [])
        cfgs = [resolve(config, rig_path=r, overrides=overrides) for r in (rig or [None])]  # type: ignore[list-item]
        base = cfgs[0]
        name = controller or base.run.controller
        hardware = [c for c in cfgs if c.rig.backend is not Backend.SIM]
        inputs = [config, *(Path(c.rig_source) for c in cfgs if c.rig_source != EMBEDDED)]
        check_output(out, option="--out", force=force, inputs=inputs)  # before the work, not after it
        t0 = time.perf_counter()
        if hardware:
            if len(cfgs) > 1 or seeds > 1 or stage2:
                raise UsageError(option="--rig", value=str(hardware[0].rig_source),
                                 rule="a real rig is tuned alone: one --rig, one seed, no --stage2")
            if m_measured is None:
                raise UsageError(option="--M", value=None, rule="a real rig needs M from `puncture-rt identify` "
                                 "(run it out of contact first)")
            ev: Evaluator = RigEvaluator(cfg=base, controller=name, duration_s=duration,
                                         out_dir=out.parent / (out.stem + "-runs"), chatter_weight=chatter_weight)
            ids = [Identification(math.nan, math.nan, math.nan, m_measured, math.nan, math.nan, 0, base.rig.name)]
            res = tune(base, ev, controller=name, identified=ids,
                       settings=TuneSettings(budget=budget, conservative=True))
        else:
            if m_measured is not None:
                ids = [Identification(math.nan, math.nan, math.nan, m_measured, math.nan, math.nan, 0, "given")]
            else:
                ids = [identify(LoadedConfig(run=c.run, rig=out_of_contact(c.rig), run_source=c.run_source,
                                             rig_source=c.rig_source)) for c in cfgs]
            rigs = [(c.rig_source, c.rig.model_dump(mode="json")) for c in cfgs]
            per = len(rigs) * seeds
            runner = make_runner(workers=workers, ray=ray, address=None)
            try:
                with progress_bar(f"tuning {name}", total=budget * per) as update:
                    sev = SimEvaluator(run=base.run.model_dump(mode="json"), rigs=rigs, seeds=list(range(seeds)),
                                       controller=name, duration_s=duration, runner=runner,
                                       chatter_weight=chatter_weight if chatter_weight is not None else CHATTER_WEIGHT,
                                       progress=lambda n: update(n, budget * per))
                    res = tune(base, sev, controller=name, identified=ids,
                               settings=TuneSettings(budget=budget, stage2=stage2, batch=max(2, runner.workers)))
            finally:
                runner.close()
        wall = time.perf_counter() - t0
        command = "puncture-rt " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        header = [f"Gains patch for {name}, written by `puncture-rt tune` (include it from a run file:",
                  f'include = ["<this file>"]). Produced by:', f"  {command}",
                  f"cost (worst case over {len(cfgs)} rig(s) x {seeds} seed(s)): before {res.before_score.cost:.4g}, "
                  f"after {res.after_score.cost:.4g}; {res.candidates} candidates, {wall:.0f} s wall."]
        write_patch(out, res.after, header, inputs=inputs, force=force)
        if json_out:
            d = res.to_dict()
            d.update({"out": str(out), "wall_s": wall, "command": command,
                      "identified": [i.to_dict() for i in ids]})
            print_json(d)
        else:
            print_tune(res)
            out_console.print(f"wrote {out} ({wall:.0f} s)")
        if res.after_score.faulted:
            err_console.print("[yellow]warning:[/] the tuned gains still fault on at least one rig/seed")

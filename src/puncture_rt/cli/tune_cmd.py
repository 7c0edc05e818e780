"""``puncture-rt tune``: the robust tune (issue 19) by default; Note 4's procedure as it was with ``--note4``."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
import shlex
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from puncture_rt.cli._common import (check_duration, controller_option, check_output, err_console, handled, out_console,
                                     print_json)
from puncture_rt.config.loading import EMBEDDED, LoadedConfig, resolve
from puncture_rt.config.numbers import BUDGET_MAX, SEEDS_MAX, WORKERS_MAX, check_number
from puncture_rt.config.rig import Backend
from puncture_rt.core.errors import UsageError


def _fmt(v: float) -> str:
    return f"{v:10.4g}" if math.isfinite(v) else f"{'-':>10s}"


def print_note4(res: Any) -> None:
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


def _row(label: str, s: Any) -> str:
    k_lo, k_hi = s.k_hat_end
    k = f"{k_lo:.3g}–{k_hi:.3g}" if math.isfinite(k_lo) else "-"
    margin = {True: "ok", False: "FAULT", None: "n/a"}[s.margin_ok]
    return (f"{label:22s} {_fmt(s.rmse_q_uN)} {_fmt(s.max_q_uN)} {_fmt(s.chatter_max_V)} {k:>19s} "
            f"{s.faults:>3d}/{len(s.outcomes):<3d} {margin:>6s} {s.cost:10.4g}")


def print_robust(res: Any) -> None:
    """Parameters, then the tuning-set and held-out figures of the paper's gains and the tuned ones."""
    q = "worst" if res.limits.quantile >= 1.0 else f"q{100 * res.limits.quantile:g}"
    out_console.print(f"controller {res.controller}: {res.candidates} candidates, {res.passes} staircase pass(es), "
                      f"{len(res.plants)} tuning and {len(res.held_out)} held-out plants × "
                      f"{len(res.spec.trajectories)} trajectories × {res.spec.window_s:g} s; chatter cap "
                      f"{res.limits.chatter_cap_V:.3g} V", soft_wrap=True)
    out_console.print(f"{'parameter':18s} {'paper':>12s} {'tuned':>12s}")
    for k in res.before:
        out_console.print(f"{k:18s} {res.before[k]:12.5g} {res.after[k]:12.5g}", soft_wrap=True)
    out_console.print(f"{'set, gains':22s} {q + ' RMSE':>10s} {q + ' MAX':>10s} {'chatter':>10s} "
                      f"{'k̂ at end':>19s} {'faults':>7s} {'margin':>6s} {'cost':>10s}", soft_wrap=True)
    out_console.print(f"{'':22s} {'µN':>10s} {'µN':>10s} {'V':>10s} {'µm/s²':>19s}", soft_wrap=True)
    for label, s in (("tuning set, paper", res.before_score), ("tuning set, tuned", res.after_score),
                     ("held-out, paper", res.before_held), ("held-out, tuned", res.after_held)):
        out_console.print(_row(label, s), soft_wrap=True)
    for label, s in (("tuned, tuning set", res.after_score), ("tuned, held-out", res.after_held)):
        for v in s.violations[:5]:
            out_console.print(f"  {label}: {v}", soft_wrap=True)
    out_console.print(f"cost on the tuning set: paper {res.before_score.cost:.4g} → tuned {res.after_score.cost:.4g} "
                      f"({100 * res.improvement:+.1f} %)", soft_wrap=True)


@contextmanager
def best_bar(description: str, *, total: int) -> Iterator[Callable[[int, float], None]]:
    """A rich progress bar on stderr that shows the best cost so far; yields ``update(done, best)``."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    prog = Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                    TextColumn("{task.percentage:>3.0f}%"), TextColumn("best {task.fields[best]}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=err_console, transient=True)
    task = prog.add_task(description, total=total, best="-")

    def update(done: int, best: float) -> None:
        prog.update(task, completed=min(done, total), best=f"{best:.4g}" if math.isfinite(best) else "-")

    with prog:
        yield update


# a typer command: one parameter per CLI option
def tune_cmd(
    config: Annotated[Path, typer.Argument(help="Run configuration: scenario, starting gains and impedance.")],
    controller: Annotated[str | None, controller_option("Controller to tune.")]
    = None,
    budget: Annotated[int, typer.Option("--budget", help="Candidates to score in all (each on every plant and "
                                        "trajectory of the tuning set).")] = 100,
    spec: Annotated[Path | None, typer.Option("--spec", help="The robust tune's spec (plant set, window, objective, "
                                              "constraints; TOML). Default: its built-in defaults.")] = None,
    stage2: Annotated[bool, typer.Option("--stage2", help="CMA-ES after the staircases, up to the budget (needs cma).")]
    = False,
    workers: Annotated[int | None, typer.Option("--workers", help="Parallel simulations (default: CPUs).")]
    = None,
    ray: Annotated[bool, typer.Option("--ray", help="Score candidates on Ray (the cluster in RAY_ADDRESS, "
                                      "else a local instance); needs the `ray` extra.")] = False,
    accept_worse: Annotated[bool, typer.Option("--accept-worse", help="Write the patch even when it scores worse "
                                               "than the starting point on the tune's own objective.")] = False,
    duration: Annotated[float | None, typer.Option("--duration", help="Seconds per run (robust: replaces the "
                                                   "spec's window_s; --note4: default the whole scenario).")] = None,
    rig: Annotated[list[Path] | None, typer.Option("--rig", help="The nominal rig file (robust: one; --note4: "
                                                   "repeatable, the worst case over all).")] = None,
    note4: Annotated[bool, typer.Option("--note4", help="Note 4's staircases from M/32 on the nominal rig(s) with the "
                                        "old cost (RMSE + chatter), instead of the robust tune.")] = False,
    seeds: Annotated[int | None, typer.Option("--seeds", help="--note4 only: rig seeds 0..K-1 per candidate.")]
    = None,
    chatter_weight: Annotated[float | None, typer.Option("--chatter-weight",
                                                         help="--note4 only: cost per V of u above 500 Hz, µN/V "
                                                              "(default 10).")] = None,
    m_measured: Annotated[float | None, typer.Option("--M", help="--note4 / a real rig: M = 1/(G·ωn²) from `identify`, "
                                                     "V·s²/µm (the sim is identified here).")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="Override a run field: key.path=value.")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Gains patch to write ([gains], [impedance]).")]
    = Path("tuned.toml"),
    json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing --out file (never an input).")]
    = False,
) -> None:
    """Tune a controller's gains on lockstep simulations; write a patch, never one worse than the start.

    By default the robust tune (docs/tuning.md): staircases from CONFIG's (the paper's) gains,
    both ways, scored by the worst-case force RMSE and MAX over a plant set (stage
    resonance, membrane stiffness, sensor noise, loads) and both trajectories, in 20 s
    windows, under hard constraints (no fault, chatter cap, k̂ settled, stable at 1.5×M̃);
    the report gives the tuning set and a held-out set apart. --note4 runs the paper's
    Note 4 from its small M̃ instead; a real rig (non-sim backend) always takes that path,
    through `run`, with half-size steps. If the result scores worse than its starting
    point, no patch is written and the exit code is 1, unless --accept-worse.
    """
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
        hardware = any(c.rig.backend is not Backend.SIM for c in cfgs)
        inputs = [config, *(Path(c.rig_source) for c in cfgs if c.rig_source != EMBEDDED)]
        if spec is not None:
            inputs.append(spec)
        check_output(out, option="--out", force=force, inputs=inputs)  # before the work, not after it
        t0 = time.perf_counter()
        if note4 or hardware:
            if spec is not None:
                raise UsageError(option="--spec", value=str(spec), rule="is the robust tune's; not with --note4 "
                                 "or a real rig")
            res, ids = _note4(cfgs, controller=controller, budget=budget, seeds=seeds or 1,
                              duration=duration, stage2=stage2, workers=workers, ray=ray,
                              chatter_weight=chatter_weight, m_measured=m_measured, out=out)
            extra: dict[str, Any] = {"identified": [i.to_dict() for i in ids]}
            what = f"cost, worst case over {len(cfgs)} rig(s) x {seeds or 1} seed(s)"
        else:
            for opt, given in (("--seeds", seeds), ("--chatter-weight", chatter_weight), ("--M", m_measured)):
                if given is not None:
                    raise UsageError(option=opt, value=given, rule="is for --note4 only (the robust tune draws its "
                                     "plants from --spec)")
            if len(cfgs) > 1:
                raise UsageError(option="--rig", value=str(rig), rule="the robust tune takes one nominal rig")
            res, inputs_more = _robust(cfgs[0], config=config, spec_path=spec, controller=controller,
                                       budget=budget, duration=duration, stage2=stage2, workers=workers, ray=ray)
            inputs = [*inputs, *inputs_more]
            check_output(out, option="--out", force=force, inputs=inputs)
            extra = {}
            what = "robust cost, worst case over the tuning set"
        _finish(res, robust=not (note4 or hardware), what=what, wall=time.perf_counter() - t0, out=out,
                inputs=inputs, force=force, accept_worse=accept_worse, json_out=json_out, extra=extra)


# the command's ending, both paths: (keyword options as the command got them)
def _finish(res: Any, *, robust: bool, what: str, wall: float, out: Path, inputs: list[Path], force: bool,
            accept_worse: bool, json_out: bool, extra: dict[str, Any]) -> None:
    """Print the result, apply the never-worse rule, write the patch."""
    from puncture_rt.apps.tuning.patch import check_never_worse, write_patch

    before, after = res.before_score.cost, res.after_score.cost
    command = "puncture-rt " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    if json_out:
        d = res.to_dict()
        d.update({"out": str(out), "wall_s": wall, "command": command, **extra,
                  "written": not (after > before) or accept_worse})
        print_json(d)
    else:
        (print_robust if robust else print_note4)(res)
    check_never_worse(before=before, after=after, accept_worse=accept_worse)
    header = [f"Gains patch for {res.controller}, written by `puncture-rt tune` (include it from a run file:",
              'include = ["<this file>"]). Produced by:', f"  {command}",
              f"{what}: before {before:.4g}, after {after:.4g}; {res.candidates} candidates, {wall:.0f} s wall."]
    write_patch(out, res.after, header, inputs=inputs, force=force)
    if not json_out:
        out_console.print(f"wrote {out} ({wall:.0f} s)")


# keyword options of the command, handed on as they came (its two paths take different ones; a bundle
# of them would be a second copy of the command's signature)
def _robust(cfg: LoadedConfig, *, config: Path, spec_path: Path | None, controller: str | None, budget: int,
            duration: float | None, stage2: bool, workers: int | None, ray: bool) -> tuple[Any, list[Path]]:
    """The robust tune (apps/tuning/robust.py) behind a progress bar; returns the result and its input files."""
    from puncture_rt.apps.sweep.engine import make_runner
    from puncture_rt.apps.tuning.robust import robust_evaluator, robust_tune
    from puncture_rt.apps.tuning.robust_spec import load_robust_spec
    from puncture_rt.config.laws import canonical
    from puncture_rt.core.errors import ConfigError

    name = canonical(controller or cfg.run.controller)
    spec = load_robust_spec(spec_path)
    if duration is not None:
        spec = spec.model_copy(update={"window_s": duration})
    if spec_path is not None:
        traj_dir = loads_dir = spec_path.parent
    elif cfg.rig_source == EMBEDDED:
        raise ConfigError(source=config, field="rig", rule="the default plant set's load rigs are looked up beside "
                          "CONFIG's rig file; name one (rig = \"../hal/sim.toml\") or give --spec")
    else:
        traj_dir, loads_dir = config.parent, Path(cfg.rig_source).parent
    inputs = [traj_dir / t for t in spec.trajectories] + [loads_dir / ld for ld in spec.plant_set.loads]
    runner = make_runner(workers=workers, ray=ray, address=None)
    try:
        ev, held = robust_evaluator(cfg, spec, controller=name, runner=runner, traj_dir=traj_dir, loads_dir=loads_dir)
        per = ev.tasks_per_candidate
        trajs = len(ev.trajectories)
        total = budget * per + 2 * len(held) * trajs + (2 * trajs if ev.margin_factor else 0)
        with best_bar(f"tuning {name}", total=total) as update:
            ev.progress = lambda n: update(n, ev.best)
            res = robust_tune(cfg, ev, held, controller=name, spec=spec, budget=budget, stage2=stage2,
                              batch=2)
    finally:
        runner.close()
    return res, inputs


# keyword options of the command, handed on as they came (see _robust)
def _note4(cfgs: list[LoadedConfig], *, controller: str | None, budget: int, seeds: int, duration: float | None,
           stage2: bool, workers: int | None, ray: bool, chatter_weight: float | None, m_measured: float | None,
           out: Path) -> tuple[Any, list[Any]]:
    """Note 4's procedure as it was (the nominal rig(s), the old cost); a real rig through `run`."""
    from puncture_rt.apps.sweep.engine import make_runner
    from puncture_rt.apps.tuning.cost import CHATTER_WEIGHT
    from puncture_rt.apps.tuning.evaluate import Evaluator, SimEvaluator
    from puncture_rt.apps.tuning.hardware import RigEvaluator
    from puncture_rt.apps.tuning.identify import Identification, identify, out_of_contact
    from puncture_rt.apps.tuning.tuner import TuneSettings, tune

    base = cfgs[0]
    name = controller or base.run.controller
    weight = chatter_weight if chatter_weight is not None else CHATTER_WEIGHT
    hardware = [c for c in cfgs if c.rig.backend is not Backend.SIM]
    if hardware:
        if len(cfgs) > 1 or seeds > 1 or stage2:
            raise UsageError(option="--rig", value=str(hardware[0].rig_source),
                             rule="a real rig is tuned alone: one --rig, one seed, no --stage2")
        if m_measured is None:
            raise UsageError(option="--M", value=None, rule="a real rig needs M from `puncture-rt identify` "
                             "(run it out of contact first)")
        ev: Evaluator = RigEvaluator(cfg=base, controller=name, duration_s=duration,
                                     out_dir=out.parent / (out.stem + "-runs"), chatter_weight=weight)
        ids = [Identification(math.nan, math.nan, math.nan, m_measured, math.nan, math.nan, 0, base.rig.name)]
        res = tune(base, ev, controller=name, identified=ids, settings=TuneSettings(budget=budget, conservative=True))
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
            with best_bar(f"tuning {name} (Note 4)", total=budget * per) as update:
                sev = SimEvaluator(run=base.run.model_dump(mode="json"), rigs=rigs, seeds=list(range(seeds)),
                                   controller=name, duration_s=duration, runner=runner, chatter_weight=weight)
                sev.progress = lambda n: update(n, min((s.cost for _, s in sev.history), default=math.inf))
                res = tune(base, sev, controller=name, identified=ids,
                           settings=TuneSettings(budget=budget, stage2=stage2, batch=max(2, runner.workers)))
        finally:
            runner.close()
    return res, ids

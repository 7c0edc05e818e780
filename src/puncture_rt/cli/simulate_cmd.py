"""``puncture-rt simulate``: a lockstep run on the simulated rig, recorded to MCAP."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from puncture_rt.cli._common import (controller_option, check_duration, check_output, err_console, handled, out_console, print_json,
                                     progress_bar)
from puncture_rt.config.controller import Adaptation, Gains
from puncture_rt.config.loading import EMBEDDED, resolve
from puncture_rt.config.numbers import SEED_MAX, check_number
from puncture_rt.analysis.session import SessionSummary
from puncture_rt.run.summary import FaultReport, MetricsBlock, RunSummary

ConfigArg = Annotated[Path | None, typer.Argument(help="Run configuration (default: embedded paper cosine run).")]
ControllerOpt = Annotated[str | None, controller_option("Override the controller (a registered law).")]
RigOpt = Annotated[Path | None, typer.Option("--rig", help="Rig file (default: the run file's, else embedded sim).")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="Override a run field: key.path=value (repeatable).")]


def print_summary(summary: RunSummary) -> None:
    """Human-readable run summary: per phase and overall force/position RMSE and MAX."""
    print_identity(summary.controller, summary.scenario, summary.rig, summary.final_state)
    print_outcome(summary)
    print_metrics_table(summary)
    print_session(summary.session)
    if summary.realtime_factor:
        out_console.print(f"{summary.realtime_factor:.1f}× real time ({summary.wall_s:.2f} s wall)")


#: above this share of limited ticks in a run, the summary warns (the saturation check trips on a
#: sustained share per window; this catches a run that stayed under it yet was limited a lot)
SATURATION_WARN_SHARE: float = 0.05


def adaptation_info(g: Gains) -> dict[str, object]:
    """Which law of k̂ the run used (gains.adaptation), with its bound, for ``--json``."""
    return {"law": g.adaptation.value, "k_m_um_s2": g.k_m,
            "k_max_um_s2": g.k_max if g.adaptation is Adaptation.PROJECTION else None,
            "leakage_per_s": g.leakage_per_s if g.adaptation is Adaptation.LEAKAGE else None}


def adaptation_line(g: Gains) -> str:
    """The line that says which law of k̂ the run used: eq. 27 verbatim or a bounded one."""
    if g.adaptation is Adaptation.PAPER:
        return "adaptation paper: eq. 27 verbatim (k̂ unbounded while |s| > μ; docs/session.md)"
    if g.adaptation is Adaptation.PROJECTION:
        return (f"adaptation projection: eq. 27 with k̂ held in [{g.k_m:g}, {g.k_max:g}] µm/s² "
                f"(not the paper's; gains.adaptation = \"paper\" for eq. 27 verbatim)")
    return (f"adaptation leakage: eq. 27 − {g.leakage_per_s:g}/s·(k̂ − k_m) "
            f"(not the paper's; gains.adaptation = \"paper\" for eq. 27 verbatim)")


def print_identity(controller: str | None, scenario: str | None, rig: str | None, final_state: str | None) -> None:
    """The line that says which run this is: controller, scenario, rig and final state."""
    out_console.print(f"controller {controller}  scenario {scenario}  rig {rig}  final state {final_state}")


def print_outcome(summary: RunSummary) -> None:
    """The latched fault, and a warning when the output was not left at the safe voltage."""
    print_fault(summary.fault)
    if summary.ticks and summary.limited_ticks > SATURATION_WARN_SHARE * summary.ticks:
        out_console.print(f"WARNING: the supervisor limited the command on {summary.limited_ticks} of "
                          f"{summary.ticks} ticks ({100.0 * summary.limited_ticks / summary.ticks:.1f} %): "
                          "the loop was not in control", style="bold red", markup=False, highlight=False)
    if not summary.output_safe:
        out_console.print("WARNING: the last write did not leave the output at the safe voltage", style="bold red")


def print_fault(f: FaultReport | None) -> None:
    """The latched fault, if any."""
    if f is not None:
        out_console.print(f.line(), style="bold red", markup=False, highlight=False)


def print_metrics_table(summary: RunSummary) -> None:
    """Force and position RMSE/MAX, overall, per phase and per window."""
    rows: list[tuple[str, MetricsBlock]] = [("overall", summary.overall)] if summary.overall is not None else []
    rows += list(summary.phases.items())
    rows += [(f"window {k}", v) for k, v in (summary.windows or {}).items()]
    _table(rows)


def print_metrics(metrics: dict[str, Any]) -> None:
    """The table of :func:`~puncture_rt.analysis.metrics.summarize`'s result (``replay metrics``)."""
    rows = [("overall", MetricsBlock.model_validate(metrics["overall"]))] if metrics.get("overall") else []
    rows += [(k, MetricsBlock.model_validate(v)) for k, v in (metrics.get("phases") or {}).items()]
    rows += [(f"window {k}", MetricsBlock.model_validate(v)) for k, v in (metrics.get("windows") or {}).items()]
    _table(rows)
    print_session(metrics.get("session"))


def print_session(session: SessionSummary | dict[str, Any] | None) -> None:
    """The per-embryo table of a puncture session (analysis.session), and a warning for each miss."""
    if session is None:
        return
    s = session if isinstance(session, SessionSummary) else SessionSummary.model_validate(session)

    def _f(v: float | None, w: int, p: int) -> str:
        return f"{v:{w}.{p}f}" if v is not None else f"{'-':>{w}s}"

    out_console.print(f"{'embryo':>6s} {'give-way s':>10s} {'force µN':>9s} {'depth µm':>9s} {'gave way':>8s} "
                      f"{'hold RMSE µm':>12s} {'retr. RMSE µm':>13s} {'final err µm':>12s} {'settle s':>8s}",
                      markup=False, highlight=False)
    for e in s.embryos:
        gw = "-" if e.gave_way is None else ("yes" if e.gave_way else "NO")
        out_console.print(f"{e.embryo:6d} {_f(e.give_way_t_s, 10, 3)} {_f(e.give_way_force_uN, 9, 1)} "
                          f"{_f(e.give_way_depth_um, 9, 2)} {gw:>8s} {_f(e.injection_rmse_um, 12, 3)} "
                          f"{_f(e.retraction_rmse_um, 13, 2)} {_f(e.retraction_final_error_um, 12, 3)} "
                          f"{_f(e.settle_s, 8, 2)}", markup=False, highlight=False)
    n = len(s.embryos)
    style = "" if s.within_final_error == n and s.gave_way == n else "bold red"
    out_console.print(f"session: {n} embryos, {s.gave_way} gave way, {s.within_final_error} within "
                      f"{s.final_error_max_um:g} µm of the retraction target", style=style,
                      markup=False, highlight=False)


def _table(rows: list[tuple[str, MetricsBlock]]) -> None:
    out_console.print(f"{'':18s} {'f RMSE µN':>10s} {'f MAX µN':>10s} {'x RMSE µm':>10s} {'x MAX µm':>10s} "
                      f"{'samples':>8s}")

    def _f(v: float | None) -> str:
        return f"{v:10.4g}" if v is not None else f"{'-':>10s}"

    for name, m in rows:
        f, p = m.force, m.position
        out_console.print(f"{name:18s} {_f(f.rmse_uN)} {_f(f.max_uN)} {_f(p.rmse_um)} {_f(p.max_um)} "
                          f"{m.samples:8d}")


def recorded_line(summary: RunSummary, out: Path) -> str:
    """"recorded N samples to FILE", saying why N exceeds the table's running samples."""
    n = summary.samples_recorded
    running = summary.overall.samples if summary.overall is not None else 0
    line = f"recorded {n} samples to {out}"
    if running and n > running:
        line += (f" ({running} while running, the table's count, and {n - running} of the stop ramp "
                 "to the safe voltage after it)")
    return line


# why: a typer command takes one parameter per CLI option
def simulate_cmd(
    config: ConfigArg = None,
    controller: ControllerOpt = None,
    rig: RigOpt = None,
    seed: Annotated[int | None, typer.Option("--seed", help="Random seed of the simulated rig, an int64 ≥ 0.")] = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Run length, s (default: the scenario's).")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="MCAP file to record every sample to.")] = None,
    set_: SetOpt = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing --out file (never an input).")] = False,
) -> None:
    """Run a scenario in lockstep on the simulated rig (deterministic for a seed) and summarize it.

    A supervisor fault is a result of the simulation: it is reported in the summary
    (final_state, fault) and the command still exits 0.
    """
    from puncture_rt.core.compile import jit
    from puncture_rt.run.clocks.lockstep import require_simulated, simulate, warm_up

    with handled():
        overrides = list(set_ or [])
        check_number("--seed", seed, integer=True, ge=0, le=SEED_MAX)
        if seed is not None:
            overrides.append(f"seed={seed}")
        cfg = resolve(config, rig_path=rig, overrides=overrides)
        require_simulated(cfg, command="simulate")
        check_duration(duration)
        check_output(out, option="--out", force=force, create=True,
                     inputs=[config, None if cfg.rig_source == EMBEDDED else cfg.rig_source])
        total_s = duration if duration is not None else cfg.run.scenario.duration_s
        # so that the real-time factor below is the simulation's, not the compiler's (the
        # ahead-of-time kernels are machine code already: nothing to compile or load)
        if jit.ENABLED and not jit.describe()["aot"]:
            with err_console.status("loading the compiled hot path (the very first run compiles it, once)"):
                warm_up()
        with progress_bar("simulating", total=int(total_s * cfg.run.rate_hz)) as update:
            res = simulate(cfg, controller=controller, duration_s=duration, out_path=out, progress=update)
        summary = res.summary
        if json_out:
            print_json({**summary.to_dict(), "adaptation": adaptation_info(cfg.run.gains)})
        else:
            print_summary(summary)
            out_console.print(adaptation_line(cfg.run.gains), markup=False, highlight=False)
            if out is not None:
                out_console.print(recorded_line(summary, out))
                out_console.print(f"next: puncture-rt replay plot {out} -o plot.png, or open it in Foxglove "
                                  "(docs/foxglove-layout.json)")
            else:
                out_console.print("next: add --out run.mcap to record every sample, --controller aretdic_i "
                                  "(or tdic, artdic) to compare, configs/cell-puncture.toml for the puncture")
        if summary.interrupted:
            raise typer.Exit(130)

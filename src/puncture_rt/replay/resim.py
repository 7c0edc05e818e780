"""``replay resimulate``: run a recording's resolved config and seed again, on the simulated rig.

With another controller or other gains (``--set``), this answers "what would X have done
on this run?". A ``simulate`` recording (lockstep clock) is re-run through
:func:`~puncture_rt.run.clocks.lockstep.simulate`; with nothing changed its samples come out
identical. A ``run`` recording (fixed-rate clock) is re-run on its recorded tick times:
each recorded (seq, t_ns, lateness) goes to the same loop body in order, missed periods
inferred from the gaps between deadlines, the arm and start commands at the recorded
ticks (the lockstep replay of docs/realtime.md). Ticks past the end of the recording
(when the new run lasts longer) follow at the nominal period.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Sequence
from typing import Any

import numpy as np

from puncture_rt.analysis.metrics import running_samples, summarize
from puncture_rt.config._base import apply_overrides, validate
from puncture_rt.config.loading import LoadedConfig, load_rig
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import RecordingError
from puncture_rt.core.output import save_figure
from puncture_rt.recording.reader import Recording, read_ours


@dataclass(frozen=True, slots=True)
class Resimulation:
    """The recorded run and its re-simulation.

    Attributes
    ----------
    original, resimulated
        Metric summaries (``summarize`` form, plus ``controller`` and ``fault``).
    clock
        ``"lockstep"`` or ``"recorded ticks"``.
    identical
        Whether the re-simulated samples equal the recorded ones exactly (every field).
    samples
        The re-simulated samples.
    changes
        What differs from the recording: the controller and each ``--set`` override.
    """

    original: dict[str, Any]
    resimulated: dict[str, Any]
    clock: str
    identical: bool
    samples: np.ndarray
    recorded: np.ndarray
    phase_names: list[str]
    changes: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (without the samples)."""
        return {"original": self.original, "resimulated": self.resimulated, "clock": self.clock,
                "identical": self.identical, "changes": self.changes, "notes": self.notes}


def _config(rec: Recording, path: Path) -> tuple[dict[str, Any], dict[str, Any], str]:
    meta = rec.metadata.get("run") or {}
    conf = meta.get("config")
    if not isinstance(conf, dict) or not isinstance(conf.get("run"), dict) or not isinstance(conf.get("rig"), dict):
        raise RecordingError(path=path, reason="has no resolved run configuration in its metadata")
    return copy.deepcopy(conf["run"]), copy.deepcopy(conf["rig"]), str(meta.get("clock", "lockstep"))


def _fault_of(rec: Recording) -> dict[str, Any] | None:
    for ev in rec.events:
        if ev.get("kind") == "fault":
            d = ev.get("detail")
            return d if isinstance(d, dict) else {"check": str(d)}
    return None


def _summary(samples: np.ndarray, phase_names: list[str], controller: str,
             fault: dict[str, Any] | None) -> dict[str, Any]:
    out = summarize(running_samples(samples), phase_names)
    out["controller"] = controller
    out["fault"] = fault
    return out


def resimulate(path: str | Path, *, controller: str | None = None, overrides: list[str] | None = None,
               rig_path: Path | None = None, out_path: Path | None = None) -> Resimulation:
    """Re-run a recording with the same config and seed, or with the changes given.

    Parameters
    ----------
    path
        The ``.mcap`` recording.
    controller
        Run this controller instead of the recorded one.
    overrides
        ``key.path=value`` run-field overrides (gains, impedance, ...).
    rig_path
        Simulated rig file to use instead of the recorded rig (needed when the recording
        was made on a real rig).
    out_path
        MCAP file to record the re-simulation to.

    Raises
    ------
    RecordingError
        The file cannot be read or has no resolved configuration.
    ConfigError
        An override is invalid, or the rig is not a simulated one.
    """
    p = Path(path)
    rec = read_ours(p)
    run_d, rig_d, clock = _config(rec, p)
    changes: list[str] = []
    if controller is not None and controller != run_d.get("controller"):
        changes.append(f"controller={controller}")
        run_d["controller"] = controller
    for o in overrides or []:
        changes.append(o)
    apply_overrides(run_d, list(overrides or []), source=str(p))
    run = validate(RunConfig, run_d, source=f"{p} (recorded run config)")
    rig = load_rig(rig_path) if rig_path is not None else validate(RigConfig, rig_d, source=f"{p} (recorded rig)")
    from puncture_rt.run.clocks.lockstep import require_sim_backend

    require_sim_backend(rig.backend.value, source=str(rig_path) if rig_path is not None else f"{p} (recorded rig)",
                        command="replay resimulate", hint="give a simulated rig file with --rig")
    if rig_path is not None:
        changes.append(f"rig={rig_path}")
    cfg = LoadedConfig(run=run, rig=rig, run_source=f"{p} (recorded)", rig_source=str(rig_path or f"{p} (recorded)"))
    recorded = rec.samples
    dt = run.gains.dt_s
    notes: list[str] = []
    orig_fault = _fault_of(rec)
    running = running_samples(recorded)
    duration: float | None = None
    if orig_fault is None and len(running) and clock == "lockstep":
        if abs(len(running) * dt - run.scenario.duration_s) > 0.5 * dt:
            duration = len(running) * dt   # the recorded length (simulate --duration)
    elif orig_fault is None and len(running):
        duration = _recorded_limit_s(rec)  # run --duration: the stop came on the same tick
    if rec.truncated:
        notes.append(f"the recording is truncated ({rec.warning}); its config is re-run in full")
        duration = None
    if clock == "lockstep":
        from puncture_rt.run.clocks.lockstep import simulate

        res = simulate(cfg, duration_s=duration, out_path=out_path)
        samples = res.samples
        fault = res.summary.fault.model_dump() if res.summary.fault is not None else None
        clock_name = "lockstep"
    else:
        samples, fault = _replay_ticks(cfg, rec, duration, out_path)
        clock_name = "recorded ticks"
    identical = samples.shape == recorded.shape and samples.tobytes() == recorded.tobytes()
    recorded_controller = str(_config(rec, p)[0].get("controller"))
    return Resimulation(original=_summary(recorded, rec.phase_names, recorded_controller, orig_fault),
                        resimulated=_summary(samples, rec.phase_names, run.controller, fault),
                        clock=clock_name, identical=identical, samples=samples, recorded=recorded,
                        phase_names=rec.phase_names, changes=changes, notes=notes)


def _recorded_limit_s(rec: Recording) -> float | None:
    """The scenario length that stops a re-run on the recorded stop tick (fixed-rate clock), s."""
    start = _start_event(rec)
    st = rec.samples["state"]
    from puncture_rt.core.lifecycle import State

    run_idx = np.nonzero(st == int(State.RUNNING))[0]
    if start is None or len(run_idx) == 0 or run_idx[-1] + 1 >= len(st):
        return None
    return (int(rec.samples["t_ns"][run_idx[-1] + 1]) - int(start["t_ns"])) * 1e-9


def _start_event(rec: Recording) -> dict[str, Any] | None:
    return next((ev for ev in rec.events if ev.get("kind") == "transition"
                 and (ev.get("detail") or {}).get("to") == "running"), None)


def _replay_ticks(cfg: LoadedConfig, rec: Recording, duration_s: float | None,
                  out_path: Path | None) -> tuple[np.ndarray, dict[str, Any] | None]:
    """Run the lockstep driver on the recording's tick times (see the module docstring).

    The run driver's :class:`~puncture_rt.run.clocks.lockstep.ReplayClock` replays them; the
    automatic START comes at the recorded START's deadline, as ``run``'s arm time put it.
    """
    from puncture_rt.run.clocks.lockstep import simulate, tick_times

    period = round(cfg.run.gains.dt_s * 1e9)
    start = _start_event(rec)
    arm_ticks = int(start["t_ns"]) // period if start is not None else 0
    res = simulate(cfg, duration_s=duration_s, out_path=out_path, tick_schedule=tick_times(rec.samples, period),
                   arm_ticks=arm_ticks)
    fault = res.summary.fault
    return res.samples, fault.model_dump() if fault is not None else None


def plot_both(res: Resimulation, out: Path, *, title: str = "", force: bool = False,
              inputs: Sequence[str | Path | None] = ()) -> None:
    """Force, force error and position of the recording and the re-simulation on one figure.

    Written by the output policy (:func:`~puncture_rt.core.output.save_figure`): never onto
    one of ``inputs``, an existing file only with ``force``.
    """
    from puncture_rt.replay.plot import plot_overlay

    plot_overlay([(res.recorded, f"recorded ({res.original['controller']})"),
                  (res.samples, f"re-simulated ({res.resimulated['controller']})")], out,
                 title=title or "recorded vs re-simulated" + (f" ({', '.join(res.changes)})" if res.changes else ""),
                 force=force, inputs=inputs)

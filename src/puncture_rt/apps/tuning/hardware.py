"""Score candidates on the attached rig: each one is a ``run`` under the supervisor.

The staircases are the same as on the simulated rig, with half-size steps
(``conservative``). The first fault aborts the whole tuning: the supervisor has put the
output in its safe state, and a staircase step that faulted on a real cell is not one to
take again automatically. Every candidate's run is recorded to MCAP (``out_dir``), so
a tuning session can be inspected with ``replay`` afterwards.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from puncture_rt.config._base import validate
from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import PunctureError
from puncture_rt.apps.sweep.runner import Outcome, apply_patch, measure
from puncture_rt.apps.tuning.cost import CHATTER_WEIGHT, Score, score
from puncture_rt.apps.tuning.space import Patch


class TuningAbortedError(PunctureError, RuntimeError):
    """A candidate's run on the real rig ended in a supervisor fault; tuning stopped there."""

    exit_code = 4

    def __init__(self, *, candidate: int, check: str, recording: str) -> None:
        self.check = check
        super().__init__(f"tuning aborted: candidate {candidate} tripped {check} (recorded in {recording})")


@dataclass
class RigEvaluator:
    """Candidates run one after another through the real-time loop on ``cfg``'s rig."""

    cfg: LoadedConfig
    controller: str
    duration_s: float | None
    out_dir: Path
    chatter_weight: float = CHATTER_WEIGHT
    count: int = 0
    history: list[tuple[Patch, Score]] = field(default_factory=list)
    run_kwargs: dict[str, Any] = field(default_factory=dict)

    def score(self, patches: Sequence[Patch]) -> list[Score]:
        """Run each candidate in turn; raise TuningAbortedError on the first fault."""
        from puncture_rt.service.realtime import run
        from puncture_rt.recording.reader import read_recording

        out: list[Score] = []
        base = self.cfg.run.model_dump(mode="json")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        for p in patches:
            run_cfg = validate(RunConfig, apply_patch(base, p), source="<tune candidate>")
            cfg = LoadedConfig(run=run_cfg, rig=self.cfg.rig, run_source=self.cfg.run_source,
                               rig_source=self.cfg.rig_source)
            path = self.out_dir / f"tune-{self.count:04d}.mcap"
            summary = run(cfg, controller=self.controller, duration_s=self.duration_s, out_path=path, install_signals=False,
                          **self.run_kwargs)
            rec = read_recording(path)
            rmse, fmax, prmse, hf, ran = measure(rec.samples, run_cfg.gains.dt_s)
            fault = summary.fault
            planned = self.duration_s or run_cfg.scenario.duration_s
            o = Outcome(self.count, self.cfg.rig_source, run_cfg.seed, self.controller, rmse, fmax, prmse, hf,
                        fault.check if fault else None, fault.t_ns * 1e-9 if fault else None,
                        ran, planned, summary.wall_s, m_tilde=float(run_cfg.gains.M_tilde))
            sc = score([o], chatter_weight=self.chatter_weight)
            self.count += 1
            self.history.append((p, sc))
            out.append(sc)
            if fault:
                raise TuningAbortedError(candidate=self.count - 1, check=fault.check, recording=str(path))
        return out

"""``tune``: Note 4's staircases, then optionally CMA-ES, over one or more rigs and seeds."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from puncture_rt.config.laws import canonical
from puncture_rt.core.errors import UsageError
from puncture_rt.config.loading import LoadedConfig
from puncture_rt.apps.sweep.runner import Outcome
from puncture_rt.apps.tuning.cmaes import cma_stage
from puncture_rt.apps.tuning.cost import Score
from puncture_rt.apps.tuning.evaluate import Evaluator
from puncture_rt.apps.tuning.identify import Identification
from puncture_rt.apps.tuning.space import P, Patch, note4_applies, params_for, uses_p
from puncture_rt.apps.tuning.staircase import Trial, note4_stairs, note4_start, walk

#: M̃ starts at M/32 ("a very small value", Note 4 step 2).
M_TILDE_START_FRACTION: float = 1.0 / 32.0


@dataclass(frozen=True, slots=True)
class TuneSettings:
    """How to tune.

    Attributes
    ----------
    budget
        Candidates scored in all (the "before" point, stage 1 and stage 2); each runs on
        every rig and seed.
    stage2
        Run CMA-ES after the staircases, up to the budget.
    conservative
        Half-size steps (a real rig).
    tol
        Relative cost rise that counts as "degradation" and stops a staircase.
    batch
        Rungs scored at once (parallel).
    """

    budget: int = 200
    stage2: bool = False
    conservative: bool = False
    tol: float = 0.02
    batch: int = 2
    seed: int = 0


@dataclass(frozen=True, slots=True)
class TuneResult:
    """What ``tune`` found."""

    controller: str
    before: Patch
    after: Patch
    before_score: Score
    stage1_score: Score
    after_score: Score
    m_identified: float
    m_tilde_start: float
    candidates: int
    generations: int
    trials: list[Trial] = field(default_factory=list)

    @property
    def improvement(self) -> float:
        """Relative cost reduction, after against before (positive: better)."""
        b = self.before_score.cost
        return (b - self.after_score.cost) / b if b > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        def sc(s: Score) -> dict[str, Any]:
            return {"cost": s.cost, "runs": [_outcome(o) for o in s.outcomes]}

        return {"controller": self.controller, "before": self.before, "after": self.after,
                "before_score": sc(self.before_score), "stage1_score": sc(self.stage1_score),
                "after_score": sc(self.after_score), "improvement": self.improvement,
                "m_identified": self.m_identified, "m_tilde_start": self.m_tilde_start,
                "candidates": self.candidates, "generations": self.generations,
                "trials": [{"note": t.note, "key": t.key, "value": t.value, "cost": t.cost, "fault": t.fault,
                            "kept": t.kept} for t in self.trials]}


def _outcome(o: Outcome) -> dict[str, Any]:
    return {"rig": o.rig_source, "seed": o.seed, "force_rmse_uN": o.force_rmse_uN, "force_max_uN": o.force_max_uN,
            "u_above_500Hz_rms_V": o.u_hf_rms_V, "fault": o.fault, "fault_t_s": o.fault_t_s, "error": o.error}


def current_values(cfg: LoadedConfig, controller: str) -> Patch:
    """The run's values of every parameter ``controller`` is tuned over (p included where used)."""
    data = cfg.run.model_dump(mode="json")
    keys = [p.key for p in params_for(controller)] + ([P.key] if uses_p(controller) else [])
    out: Patch = {}
    for k in keys:
        table, name = k.split(".", 1)
        out[k] = float(data[table][name])
    return out


def tune(cfg: LoadedConfig, evaluator: Evaluator, *, controller: str,
         identified: Sequence[Identification], settings: TuneSettings) -> TuneResult:
    """Tune ``controller``'s gains for the run in ``cfg``.

    Parameters
    ----------
    cfg
        The run (its gains and impedance are the "before" point and Note 4 step 1's impedance).
    evaluator
        Scores candidates (simulated rigs, or the real rig through ``run``).
    identified
        The identification of every rig; M̃ starts at the smallest M / 32.
    """
    name = canonical(controller)
    if not note4_applies(name):
        raise UsageError(option="controller", value=name,
                         rule="is not tuned by Note 4's staircase (it has no M̃); set its [controllers] table by hand")
    before = current_values(cfg, name)
    m_id = min(i.M for i in identified)
    m0 = m_id * M_TILDE_START_FRACTION
    before_score = evaluator.score([before])[0]
    base = dict(before)
    start = note4_start(name, base, m_tilde0=m0)
    stairs = note4_stairs(name, m_tilde0=m0, m_true=m_id, conservative=settings.conservative)
    s1, s1_score, trials = walk(stairs, start, evaluator, budget=settings.budget, batch=settings.batch,
                                tol=settings.tol, base=base)
    best, best_score, gens = s1, s1_score, 0
    if settings.stage2:
        params = list(params_for(name)) + ([P] if uses_p(name) else [])
        x0 = {**s1, **({P.key: before[P.key]} if uses_p(name) else {})}
        best, best_score, gens = cma_stage(params, x0, s1_score, evaluator, budget=settings.budget,
                                           base=base, seed=settings.seed)
    return TuneResult(controller=name, before=before, after=_complete(best, before), before_score=before_score,
                      stage1_score=s1_score, after_score=best_score, m_identified=m_id, m_tilde_start=m0,
                      candidates=evaluator.count, generations=gens, trials=trials)


def _complete(patch: Mapping[str, float], before: Mapping[str, float]) -> Patch:
    return {**before, **patch}

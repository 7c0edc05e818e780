"""Score candidates on a plant set × trajectories (and the margin runs), on the sweep engine's runner.

Every (plant, trajectory) is one :class:`~puncture_rt.apps.sweep.runner.Task`: the
trajectory's run table, the nominal rig with the plant's ``rig_patch``, the plant's seed
and the candidate's gains patch. The margin runs are the nominal rig with M̃ × the spec's
factor, one per trajectory. The tasks go to the process pool or to Ray (the runner), the
same tasks either way, so the scores are the same.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from puncture_rt.apps.sweep.runner import Outcome, Progress, Runner, Task
from puncture_rt.apps.tuning.cost import Score
from puncture_rt.apps.tuning.objective import Limits, RobustScore, robust_score
from puncture_rt.apps.tuning.plants import Plant
from puncture_rt.apps.tuning.space import M_TILDE, Patch


@dataclass(frozen=True, slots=True)
class Trajectory:
    """One trajectory: its label, the run table (CONFIG with this scenario) and the length to run, s."""

    label: str
    run: Mapping[str, Any]
    duration_s: float | None


@dataclass
class RobustEvaluator:
    """An :class:`~puncture_rt.apps.tuning.evaluate.Evaluator` on the tuning set; :meth:`evaluate` on any set.

    Parameters
    ----------
    trajectories
        Each trajectory's run table.
    nominal
        The nominal rig table (CONFIG's rig).
    plants
        The tuning set: each plant with its rig patch over ``nominal``.
    controller
        The law tuned.
    runner
        Where the tasks run.
    limits
        The constraints (:meth:`calibrate` resolves the chatter cap against the start).
    margin_factor
        M̃ × this on the nominal rig must not fault (None: no margin runs; a law without M̃).
    margin_seed
        The nominal rig's seed for the margin runs.
    """

    trajectories: Sequence[Trajectory]
    nominal: Mapping[str, Any]
    plants: Sequence[tuple[Plant, Mapping[str, Any]]]
    controller: str
    runner: Runner
    limits: Limits
    margin_factor: float | None
    margin_seed: int = 0
    progress: Progress | None = None
    count: int = 0
    best: float = math.inf
    history: list[tuple[Patch, RobustScore]] = field(default_factory=list)
    _cache: dict[tuple[tuple[str, float], ...], RobustScore] = field(default_factory=dict)

    @property
    def tasks_per_candidate(self) -> int:
        """Simulations per candidate on the tuning set (margin runs included)."""
        return len(self.plants) * len(self.trajectories) + (len(self.trajectories) if self.margin_factor else 0)

    def _tasks(self, patch: Patch, plants: Sequence[tuple[Plant, Mapping[str, Any]]], key: int) -> list[Task]:
        tasks = [Task(run=tr.run, rig=self.nominal, patch=dict(patch), seed=p.seed, controller=self.controller,
                      duration_s=tr.duration_s, rig_source=f"{p.name} {tr.label}", key=2 * key, rig_patch=rp)
                 for p, rp in plants for tr in self.trajectories]
        if self.margin_factor is not None and M_TILDE.key in patch:
            m = {**patch, M_TILDE.key: patch[M_TILDE.key] * self.margin_factor}
            tasks += [Task(run=tr.run, rig=self.nominal, patch=m, seed=self.margin_seed, controller=self.controller,
                           duration_s=tr.duration_s, rig_source=f"nominal M̃×{self.margin_factor:g} {tr.label}",
                           key=2 * key + 1) for tr in self.trajectories]
        return tasks

    def _run(self, patches: Sequence[Patch],
             plants: Sequence[tuple[Plant, Mapping[str, Any]]]) -> list[tuple[list[Outcome], list[Outcome]]]:
        tasks = [t for i, p in enumerate(patches) for t in self._tasks(p, plants, i)]
        groups: list[tuple[list[Outcome], list[Outcome]]] = [([], []) for _ in patches]
        for o in self.runner.map(tasks, self.progress):
            groups[o.key // 2][o.key % 2].append(o)
        return groups

    def evaluate(self, patches: Sequence[Patch], plants: Sequence[tuple[Plant, Mapping[str, Any]]]) -> list[RobustScore]:
        """Scores on ``plants`` (the held-out set, say); not counted against the budget."""
        return [robust_score(runs, margin, self.limits) for runs, margin in self._run(patches, plants)]

    def calibrate(self, start: Patch, chatter_vs_start: float | None) -> RobustScore:
        """Score the start; with ``chatter_vs_start``, the chatter cap becomes that × the start's worst chatter.

        "Chatter no higher than the start's" (issue 19). The start's runs that faulted are
        left out of its chatter; when none finished, the stated cap stands.
        """
        runs, margin = self._run([start], self.plants)[0]
        hf = [o.u_hf_rms_V for o in runs if o.ok and math.isfinite(o.u_hf_rms_V)]
        if chatter_vs_start is not None and hf:
            self.limits = replace(self.limits, chatter_cap_V=chatter_vs_start * max(hf))
        sc = robust_score(runs, margin, self.limits)
        self._note([start], [sc])
        return sc

    def score(self, patches: Sequence[Patch]) -> list[Score]:
        """:meth:`robust`, as the staircases and CMA-ES take it."""
        return list(self.robust(patches))

    def robust(self, patches: Sequence[Patch]) -> list[RobustScore]:
        """Robust scores on the tuning set; a candidate scored before is not run (nor counted) again."""
        keys = [tuple(sorted(p.items())) for p in patches]
        todo = [i for i, k in enumerate(keys) if k not in self._cache]
        fresh = self.evaluate([patches[i] for i in todo], self.plants) if todo else []
        self._note([patches[i] for i in todo], fresh)
        return [self._cache[k] for k in keys]

    def _note(self, patches: Sequence[Patch], scores: Sequence[RobustScore]) -> None:
        for p, s in zip(patches, scores):
            self._cache[tuple(sorted(p.items()))] = s
            self.history.append((dict(p), s))
            self.best = min(self.best, s.cost)
        self.count += len(patches)

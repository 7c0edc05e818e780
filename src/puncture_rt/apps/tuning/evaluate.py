"""Turn candidate patches into scores: on the simulated rig(s) through a runner."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from puncture_rt.apps.sweep.runner import Outcome, Progress, Runner, tasks_for
from puncture_rt.apps.tuning.cost import CHATTER_WEIGHT, Score, score
from puncture_rt.apps.tuning.space import Patch


class Evaluator(Protocol):
    """Scores candidates; ``count`` is how many candidates it has scored so far."""

    count: int

    def score(self, patches: Sequence[Patch]) -> list[Score]: ...


@dataclass
class SimEvaluator:
    """Each candidate runs once per (rig, seed) in lockstep; its score is the worst case.

    Parameters
    ----------
    run
        The run table the patches apply to.
    rigs
        (source label, rig table) pairs: every ``--rig`` file.
    seeds
        Rig seeds.
    controller
        Controller name.
    duration_s
        Scenario length per candidate, s (None: the whole scenario).
    runner
        Where the tasks run (a :class:`~puncture_rt.apps.sweep.runner.LocalRunner`).
    """

    run: Mapping[str, Any]
    rigs: Sequence[tuple[str, Mapping[str, Any]]]
    seeds: Sequence[int]
    controller: str
    duration_s: float | None
    runner: Runner
    chatter_weight: float = CHATTER_WEIGHT
    progress: Progress | None = None
    count: int = 0
    history: list[tuple[Patch, Score]] = field(default_factory=list)

    def __post_init__(self) -> None:
        from puncture_rt.run.clocks.lockstep import require_sim_backend

        for source, rig in self.rigs:  # a hardware rig is tuned by RigEvaluator, never in lockstep (an unvalidated table: default sim)
            require_sim_backend(str(rig.get("backend", "sim")), source=source, command="tune")

    @property
    def tasks_per_candidate(self) -> int:
        """Simulations per candidate."""
        return len(self.rigs) * len(self.seeds)

    def outcomes(self, patches: Sequence[Patch]) -> list[list[Outcome]]:
        """Every run of every candidate, grouped by candidate."""
        tasks = [t for i, p in enumerate(patches)
                 for t in tasks_for(self.run, self.rigs, self.seeds, p, controller=self.controller,
                                    duration_s=self.duration_s, key=i)]
        groups: list[list[Outcome]] = [[] for _ in patches]
        for o in self.runner.map(tasks, self.progress):
            groups[o.key].append(o)
        return groups

    def score(self, patches: Sequence[Patch]) -> list[Score]:
        """Worst-case score of each candidate."""
        out = [score(g, chatter_weight=self.chatter_weight) for g in self.outcomes(patches)]
        self.count += len(patches)
        self.history.extend(zip(patches, out))
        return out

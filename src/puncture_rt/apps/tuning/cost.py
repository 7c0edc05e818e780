"""The tuning cost: force RMSE + chattering + a hard penalty for a supervisor fault, worst case.

One candidate runs on every ``--rig`` file and seed; its cost is the worst of those runs
(robust tuning). Each run costs ``force RMSE [µN] + w·(rms of u above 500 Hz) [V]``; a
run the supervisor stopped costs :data:`FAULT_COST` and more the earlier it stopped, so
the optimizer still sees which faulting candidates came closer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from puncture_rt.apps.sweep.runner import Outcome

#: Cost of a run that ended in a supervisor fault, µN-equivalent (above any stable run's).
FAULT_COST: float = 1.0e4
#: Default weight of the chattering term, µN per V of u above 500 Hz.
CHATTER_WEIGHT: float = 10.0


@dataclass(frozen=True, slots=True)
class Score:
    """A candidate's cost and the run that set it."""

    cost: float
    worst: Outcome | None
    outcomes: tuple[Outcome, ...]

    @property
    def faulted(self) -> bool:
        """Any of the runs ended in a fault or an error."""
        return any(not o.ok for o in self.outcomes)


def run_cost(o: Outcome, *, chatter_weight: float = CHATTER_WEIGHT) -> float:
    """Cost of one run (see the module docstring)."""
    if o.error is not None:
        return math.inf
    if o.fault is not None:
        frac = o.ran_s / o.planned_s if o.planned_s > 0 else 0.0
        return FAULT_COST * (2.0 - min(frac, 1.0))
    c = o.force_rmse_uN + chatter_weight * o.u_hf_rms_V
    return c if math.isfinite(c) else math.inf


def score(outcomes: Sequence[Outcome], *, chatter_weight: float = CHATTER_WEIGHT) -> Score:
    """Worst-case cost over a candidate's runs (every rig file and seed)."""
    if not outcomes:
        return Score(math.inf, None, ())
    costs = [run_cost(o, chatter_weight=chatter_weight) for o in outcomes]
    i = max(range(len(costs)), key=costs.__getitem__)
    return Score(costs[i], outcomes[i], tuple(outcomes))

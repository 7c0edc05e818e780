"""Run a planned sweep on an engine (the local process pool or Ray) and tabulate it."""

from __future__ import annotations

import time
from dataclasses import dataclass

from puncture_rt.sweep.plan import SweepPlan
from puncture_rt.sweep.results import Row, git_version, rows, throughput
from puncture_rt.sweep.runner import LocalRunner, Outcome, Progress, Runner


@dataclass(frozen=True, slots=True)
class SweepResult:
    """What a sweep produced.

    Attributes
    ----------
    rows
        One row per run (see :mod:`puncture_rt.sweep.results`).
    outcomes
        The typed outcomes, in task order.
    wall_s
        Wall time of all runs, s.
    sim_s_per_wall_s
        Simulated seconds under control per wall second (the throughput).
    git_version
        Version of the code that ran (also in every row).
    engine, workers
        ``local`` or ``ray``, and the CPUs it used.
    interrupted
        Ctrl-C stopped the sweep; ``rows`` holds the runs that had finished (whole chunks).
    planned
        Runs the plan had.
    """

    rows: list[Row]
    outcomes: list[Outcome]
    wall_s: float
    sim_s_per_wall_s: float
    git_version: str
    engine: str
    workers: int
    interrupted: bool = False
    planned: int = 0

    @property
    def faulted(self) -> int:
        """Runs that ended in a fault or could not run."""
        return sum(1 for o in self.outcomes if not o.ok)


def make_runner(*, workers: int | None, ray: bool, address: str | None) -> Runner:
    """The local process pool, or a Ray runner (``address`` None: Ray's default)."""
    if ray:
        from puncture_rt.sweep.ray_runner import RayRunner

        return RayRunner(address=address, workers=workers)
    return LocalRunner(workers)


def run_sweep(plan: SweepPlan, runner: Runner, progress: Progress | None = None,
              chunk: int | None = None) -> SweepResult:
    """Run every task of ``plan`` on ``runner`` and build the rows.

    Tasks go to the runner in chunks (default: 4 per worker) so that a Ctrl-C keeps the
    chunks already finished: the result then says ``interrupted`` and holds their rows.
    """
    version = git_version()
    size = max(1, chunk if chunk is not None else 4 * runner.workers)
    outcomes: list[Outcome] = []
    interrupted = False
    t0 = time.perf_counter()
    try:
        for i in range(0, len(plan.tasks), size):
            outcomes.extend(runner.map(plan.tasks[i:i + size], progress))
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    done = plan.tasks[:len(outcomes)]
    points = [plan.point_of(t) for t in done]
    return SweepResult(rows=rows(done, outcomes, points, version), outcomes=outcomes, wall_s=wall,
                       sim_s_per_wall_s=throughput(outcomes, wall), git_version=version, engine=runner.engine,
                       workers=runner.workers, interrupted=interrupted, planned=len(plan.tasks))

"""Run a planned sweep on an engine (the local process pool or Ray) and tabulate it."""

from __future__ import annotations

import time
from dataclasses import dataclass

from puncture_rt.apps.sweep.plan import SweepPlan
from puncture_rt.apps.sweep.results import Row, git_version, rows, throughput
from puncture_rt.apps.sweep.runner import MAX_BATCH, LocalRunner, Outcome, Progress, Runner


@dataclass(frozen=True, slots=True)
class SweepResult:
    """What a sweep produced.

    Attributes
    ----------
    rows
        One row per run (see :mod:`puncture_rt.apps.sweep.results`).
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
        Ctrl-C stopped the sweep; ``rows`` holds the runs that had finished (whole chunks, see :func:`run_sweep`).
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
        from puncture_rt.apps.sweep.ray_runner import RayRunner

        return RayRunner(address=address, workers=workers)
    return LocalRunner(workers)


#: Wall time a chunk of a sweep aims at, s: what a Ctrl-C can lose at most, about.
CHUNK_S: float = 2.0


def run_sweep(plan: SweepPlan, runner: Runner, progress: Progress | None = None,
              chunk: int | None = None, chunk_s: float = CHUNK_S) -> SweepResult:
    """Run every task of ``plan`` on ``runner`` and build the rows.

    Tasks go to the runner in chunks so that a Ctrl-C keeps the chunks already finished:
    the result then says ``interrupted`` and holds their rows. ``chunk`` fixes the
    chunk's size; by default the first is 4 tasks per worker and each next one is sized
    from the last one's wall time to take about ``chunk_s`` (growing at most 4× a step,
    at most 4·MAX_BATCH tasks per worker). A chunk ends when its slowest worker is done,
    and the runner splits it into about 4 batches per worker: chunks of a few compiled
    runs would leave workers idle at every chunk's end and send one run per batch.
    """
    version = git_version()
    lo = max(1, 4 * runner.workers)
    size = max(1, chunk if chunk is not None else lo)
    most = 4 * MAX_BATCH * max(1, runner.workers)
    outcomes: list[Outcome] = []
    interrupted = False
    t0 = time.perf_counter()
    try:
        i = 0
        while i < len(plan.tasks):
            t_chunk = time.perf_counter()
            part = runner.map(plan.tasks[i:i + size], progress)
            outcomes.extend(part)
            i += len(part)
            wall = time.perf_counter() - t_chunk
            if chunk is None:
                grown = 4 * size if wall <= 0 else round(size * chunk_s / wall)
                size = max(lo, min(most, 4 * size, grown))
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    done = plan.tasks[:len(outcomes)]
    points = [plan.point_of(t) for t in done]
    return SweepResult(rows=rows(done, outcomes, points, version), outcomes=outcomes, wall_s=wall,
                       sim_s_per_wall_s=throughput(outcomes, wall), git_version=version, engine=runner.engine,
                       workers=runner.workers, interrupted=interrupted, planned=len(plan.tasks))

"""From a sweep file to the list of tasks it makes, every swept value checked up front."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from puncture_rt.config._base import validate
from puncture_rt.config.loading import resolve
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import ConfigError
from puncture_rt.apps.sweep.runner import Task, apply_patch
from puncture_rt.apps.sweep.spec import M_RATIO_KEY, SweepSpec, Value, load_spec, relative_to, split_point


@dataclass(frozen=True, slots=True)
class SweepPlan:
    """A sweep ready to run.

    Attributes
    ----------
    spec, spec_path
        The sweep file and where it is.
    run_source, rig_source
        The run and rig files it resolved to.
    points
        The parameter points (swept key → value), in task order.
    tasks
        One task per (point, controller, seed); ``task.key`` is its index here.
    inputs
        Every input file (an output must not overwrite one).
    """

    spec: SweepSpec
    spec_path: Path
    run_source: str
    rig_source: str
    points: list[dict[str, Value]]
    tasks: list[Task]
    inputs: list[Path]

    def point_of(self, task: Task) -> dict[str, Value]:
        """The parameter point a task runs."""
        n = len(self.tasks) // max(1, len(self.points))
        return self.points[task.key // max(1, n)]


def _check_axis(spec_path: Path, key: str, values: list[Value], run: dict[str, Any], rig: dict[str, Any]) -> None:
    """Each value of one axis, applied alone to the base files, must pass their schema."""
    for v in values:
        rp, gp, ratio = split_point({key: v})
        try:
            if ratio is not None:
                if isinstance(v, bool) or not isinstance(v, int | float) or not float(v) > 0:
                    raise ConfigError(source=spec_path, field=f"params.{key}", rule=f"must be > 0 (got {v!r})")
                continue
            if gp:
                validate(RigConfig, apply_patch(rig, gp), source=spec_path)
            if rp:
                validate(RunConfig, apply_patch(run, rp), source=spec_path)
        except ConfigError as exc:
            if exc.source == str(spec_path) and exc.field.startswith("params."):
                raise
            raise ConfigError(source=spec_path, field=f"params.{key}",
                              rule=f"value {v!r}: {exc.field + ': ' if exc.field else ''}{exc.rule}") from None


def plan(spec_path: str | Path) -> SweepPlan:
    """Load a sweep file and expand it into tasks (ConfigError for any bad file or value)."""
    path = Path(spec_path)
    spec = load_spec(path)
    run_path = relative_to(path, spec.run)
    rig_path = relative_to(path, spec.rig) if spec.rig is not None else None
    base = resolve(run_path, rig_path=rig_path)
    from puncture_rt.run.clocks.lockstep import require_simulated  # the kernels' modules: only past the files

    require_simulated(base, command="sweep")  # before any worker starts
    run = base.run.model_dump(mode="json")
    rig = base.rig.model_dump(mode="json")
    for key, axis in spec.params.items():
        if key == "rig.backend":
            raise ConfigError(source=path, field=f"params.{key}", rule="a sweep runs lockstep on the simulated "
                                                                       "rig: its backend is not a sweep axis")
        _check_axis(path, key, axis.extremes(), run, rig)
    if M_RATIO_KEY in spec.params and (base.rig.sim is None or "gains.M_tilde" in spec.params):
        raise ConfigError(source=path, field=f"params.{M_RATIO_KEY}",
                          rule="needs a simulated rig and no gains.M_tilde axis beside it")
    points = spec.points()  # sized by the spec's own check (run_count ≤ max_runs) before it was built
    controllers = list(spec.controllers) if spec.controllers else [base.run.controller]
    seeds = spec.seed_list
    tasks: list[Task] = []
    for point in points:
        rp, gp, ratio = split_point(point)
        for name in controllers:
            for seed in seeds:
                tasks.append(Task(run=run, rig=rig, patch=rp, seed=seed, controller=name, duration_s=spec.duration_s,
                                  rig_source=base.rig_source, key=len(tasks), rig_patch=gp, m_tilde_over_m=ratio))
    inputs = [path, run_path] + ([Path(base.rig_source)] if Path(base.rig_source).exists() else [])
    return SweepPlan(spec=spec, spec_path=path, run_source=base.run_source, rig_source=base.rig_source,
                     points=points, tasks=tasks, inputs=inputs)

"""Run many lockstep simulations on a local process pool.

A :class:`Task` is plain picklable data (run and rig tables, patches of each, seed,
controller, duration), so the same task can go to another executor
(:class:`~puncture_rt.apps.sweep.ray_runner.RayRunner`) and come back as the same typed
:class:`Outcome`. :func:`run_task` is the one place that
turns a task into a simulation and its measurements.

The pool sends tasks to its workers in batches (:func:`run_batch`; :func:`batches`
shrink towards the end), and its workers live as long as the runner: a compiled lockstep run of a few ms would
otherwise be dwarfed by a pickling round trip per run and by each worker importing the
package and loading the JIT cache again. Batching changes nothing in the results: each
task is still one :func:`run_task`, outcomes come back in task order.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Annotated, Any, Protocol

import numpy as np
from pydantic import TypeAdapter, ValidationError

from puncture_rt.core.compile import jit
from puncture_rt.analysis.metrics import MetricsAccumulator, running_values
from puncture_rt.analysis.spectrum import band_rms
from puncture_rt.config._base import validate
from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import ConfigError
from puncture_rt.core.lifecycle import State

#: Called after each task with the number of tasks the runner has finished so far.
Progress = Callable[[int], None]

#: Fraction of the run skipped before the chattering is measured (the start transient).
TRANSIENT_FRACTION: float = 0.2


@dataclass(frozen=True, slots=True)
class Task:
    """One lockstep simulation, as picklable data.

    Attributes
    ----------
    run
        The run table (a run file's content, or ``RunConfig.model_dump(mode="json")``).
    rig
        The rig table (a rig file's content, or ``RigConfig.model_dump(mode="json")``).
    patch
        ``{"gains.M_tilde": 5e-7, ...}``: dotted run keys set over ``run``.
    seed
        Seed of the simulated rig (replaces the run's).
    controller
        Controller name; None keeps the run's.
    duration_s
        Stops the scenario early, s; None runs all of it.
    rig_source
        Where the rig table came from (a label for the outcome).
    key
        The caller's identifier, returned in the outcome.
    rig_patch
        ``{"sim.stage.resonance_hz": 200.0, ...}``: dotted rig keys set over ``rig``.
    m_tilde_over_m
        Sets ``gains.M_tilde`` to this multiple of the (patched) rig's true M = 1/(G·ωn²)
        (without load); None leaves M̃ as the run and patch give it.
    """

    run: Mapping[str, Any]
    rig: Mapping[str, Any]
    patch: Mapping[str, Any] = field(default_factory=dict)
    seed: int = 0
    controller: str | None = None
    duration_s: float | None = None
    rig_source: str = ""
    key: int = 0
    rig_patch: Mapping[str, Any] = field(default_factory=dict)
    m_tilde_over_m: float | None = None

    def resolved_rig(self) -> RigConfig:
        """The task's rig table with its patch, validated (raises ConfigError)."""
        return validate(RigConfig, apply_patch(dict(self.rig), self.rig_patch),
                        source=self.rig_source or "<sweep task rig>")

    def resolved(self, *, rig: RigConfig | None = None, like: RunConfig | None = None) -> LoadedConfig:
        """The task's configuration, validated (raises ConfigError for a bad patch).

        ``rig``: :meth:`resolved_rig`, already validated (tasks of a batch share it).
        ``like``: the validated run of a task that differs from this one in its seed
        alone (:meth:`run_key`); only the seed is then validated, against the same field.
        """
        if rig is None:
            rig = self.resolved_rig()
        if like is not None and type(self.seed) is int:
            try:
                run = like.model_copy(update={"seed": _SEED.validate_python(self.seed)})
            except ValidationError:
                pass  # the full validation below names the field
            else:
                return LoadedConfig(run=run, rig=rig, run_source="<sweep task>", rig_source=self.rig_source)
        data = apply_patch(dict(self.run), self.patch)
        if self.m_tilde_over_m is not None:
            if rig.sim is None:
                raise ConfigError(source=self.rig_source or "<sweep task rig>", field="sim",
                                  rule="M_tilde_over_M needs a simulated rig (its true M)")
            data = apply_patch(data, {"gains.M_tilde": self.m_tilde_over_m * rig.sim.stage.M_true()})
        data["seed"] = self.seed
        if self.controller is not None:
            data["controller"] = self.controller
        run = validate(RunConfig, data, source="<sweep task>")
        return LoadedConfig(run=run, rig=rig, run_source="<sweep task>", rig_source=self.rig_source)

    def rig_key(self) -> tuple[int, str, str]:
        """Equal for tasks of one batch whose rigs resolve alike (same table object, source and patch)."""
        return id(self.rig), self.rig_source, repr(sorted(self.rig_patch.items()))

    def run_key(self) -> tuple[object, ...]:
        """Equal for tasks of one batch whose runs resolve alike but for the seed."""
        return (self.rig_key(), id(self.run), repr(sorted(self.patch.items())), self.m_tilde_over_m,
                self.controller)


#: The seed field's own validator (its bounds), for a run copied from a sibling task (Task.resolved).
_SEED: TypeAdapter[int] = TypeAdapter(Annotated[int, RunConfig.model_fields["seed"]])


@dataclass(frozen=True, slots=True)
class Outcome:
    """What one task measured.

    Attributes
    ----------
    key, rig_source, seed, controller
        Copied from the task.
    force_rmse_uN, force_max_uN
        RMSE and MAX of f − f_d over the running samples, µN: the ``overall`` metrics of
        :func:`~puncture_rt.analysis.metrics.summarize` (finite errors only; NaN with none).
    position_rmse_um
        RMSE of x − x_d, µm (likewise).
    u_hf_rms_V
        rms of the applied command above 500 Hz, past the first 20 % (the chattering), V.
    fault
        The supervisor check that stopped the run, or None.
    fault_t_s
        When it tripped, s from the start; None without a fault.
    ran_s, planned_s
        Simulated time that ran under control, and that was planned, s.
    wall_s
        Wall time of the simulation, s.
    error
        Why the task could not run (an invalid candidate), or None.
    m_tilde
        The M̃ the run used (``gains.M_tilde``); None when it could not run.
    k_hat_end
        The recorded ``k_hat`` slot on the last running sample (the adaptive gain k̂ of eq. 27,
        µm/s², for the laws that have one); NaN when nothing ran.
    k_hat_drift
        |k̂(end) − k̂(¾ of the running time)| / |k̂(end)|: how far k̂ still moved over the last
        quarter (the robust tuner's "k̂ settled" check); NaN when nothing ran.
    """

    key: int
    rig_source: str
    seed: int
    controller: str
    force_rmse_uN: float
    force_max_uN: float
    position_rmse_um: float
    u_hf_rms_V: float
    fault: str | None
    fault_t_s: float | None
    ran_s: float
    planned_s: float
    wall_s: float
    error: str | None = None
    m_tilde: float | None = None
    k_hat_end: float = math.nan
    k_hat_drift: float = math.nan

    @property
    def ok(self) -> bool:
        """Ran to the end without a fault or an error."""
        return self.fault is None and self.error is None


def apply_patch(data: Mapping[str, Any], patch: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with each dotted key of ``patch`` set (tables copied, not shared)."""
    out = dict(data)
    for key, value in patch.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            node[part] = dict(child) if isinstance(child, Mapping) else {}
            node = node[part]
        node[parts[-1]] = value
    return out


class Measure:
    """The measurements of :class:`Outcome`, taken from blocks of samples as they come.

    Fed by ``simulate(observe=...)`` (blocks lent, no sample kept) or with a whole
    recording (:func:`measure`): tracking metrics from
    :class:`~puncture_rt.analysis.metrics.MetricsAccumulator` (the one place of their
    equations), and the applied command of the running samples for the chattering.
    """

    __slots__ = ("_acc", "_u", "_kh", "_k")

    def __init__(self) -> None:
        self._acc = MetricsAccumulator()
        self._u = np.zeros(0)
        self._kh = np.zeros(0)
        self._k = 0

    def __call__(self, block: np.ndarray) -> None:
        """Take one block of samples (any states; not kept)."""
        self._acc.add(block)
        n = len(block)
        if self._k + n > len(self._u):
            size = max(2 * len(self._u), self._k + n, 1 << 16)
            self._u, self._kh = _grown(self._u, size, self._k), _grown(self._kh, size, self._k)
        state, u, kh = block["state"], block["u_v"], block["k_hat"]
        if not jit.ENABLED:
            state, u, kh = state.tolist(), u.tolist(), kh.tolist()
        running_values(state, kh, n, int(State.RUNNING), self._kh, self._k)
        self._k = running_values(state, u, n, int(State.RUNNING), self._u, self._k)

    def result(self, dt_s: float) -> tuple[float, float, float, float, float]:
        """(force RMSE µN, force MAX µN, position RMSE µm, u above 500 Hz V, running time s)."""
        o = self._acc.overall()
        n = o["samples"]
        if not n:
            nan = math.nan
            return nan, nan, nan, 0.0, 0.0

        def num(v: float | None) -> float:
            return math.nan if v is None else float(v)

        return (num(o["force"]["rmse_uN"]), num(o["force"]["max_uN"]), num(o["position"]["rmse_um"]),
                band_rms(self._u[int(n * TRANSIENT_FRACTION):n], dt_s), n * dt_s)


    def k_hat(self) -> tuple[float, float]:
        """(k̂ on the last running sample, its relative change over the last quarter); NaN if none ran."""
        if not self._k:
            return math.nan, math.nan
        end, then = float(self._kh[self._k - 1]), float(self._kh[(3 * (self._k - 1)) // 4])
        return end, (abs(end - then) / abs(end) if end != 0.0 else abs(end - then))


def _grown(buf: np.ndarray, size: int, k: int) -> np.ndarray:
    out = np.zeros(size)
    out[:k] = buf[:k]
    return out


def measure(samples: np.ndarray, dt_s: float) -> tuple[float, float, float, float, float]:
    """:meth:`Measure.result` of recorded samples (any states)."""
    m = Measure()
    m(samples)
    return m.result(dt_s)


def _error_outcome(task: Task, exc: ConfigError) -> Outcome:
    name = str(task.controller or task.run.get("controller", RunConfig.model_fields["controller"].default))
    nan = math.nan
    return Outcome(task.key, task.rig_source, task.seed, name, nan, nan, nan, nan, None, None, 0.0,
                   task.duration_s or 0.0, 0.0, error=str(exc))


def _simulate(task: Task, cfg: LoadedConfig) -> Outcome:
    """Simulate ``task``'s resolved configuration in lockstep and measure it."""
    from puncture_rt.run.clocks.lockstep import simulate

    planned = task.duration_s if task.duration_s is not None else cfg.run.scenario.duration_s
    m = Measure()
    t0 = time.perf_counter()
    res = simulate(cfg, duration_s=task.duration_s, keep_samples=False, observe=m)
    wall = time.perf_counter() - t0
    rmse, fmax, prmse, hf, ran = m.result(cfg.run.gains.dt_s)
    fault = res.summary.fault
    k_end, k_drift = m.k_hat()
    return Outcome(task.key, task.rig_source, task.seed, cfg.run.controller, rmse, fmax, prmse, hf,
                   fault.check if fault else None,
                   fault.t_ns * 1e-9 if fault else None, ran, planned, wall,
                   m_tilde=float(cfg.run.gains.M_tilde), k_hat_end=k_end, k_hat_drift=k_drift)


def run_task(task: Task, *, rig: RigConfig | None = None) -> Outcome:
    """Simulate one task in lockstep and measure it (never raises for a bad candidate).

    ``rig``: the task's :meth:`Task.resolved_rig`, when the caller has it already.
    """
    try:
        cfg = task.resolved(rig=rig)
    except ConfigError as exc:
        return _error_outcome(task, exc)
    return _simulate(task, cfg)


def run_batch(tasks: Sequence[Task]) -> list[Outcome]:
    """:func:`run_task` over ``tasks`` in order, in one call (one worker round trip for the batch).

    Validation is shared where the result would be the same: tasks on the same rig table
    and rig patch share one validated (frozen) RigConfig, and tasks that differ only in
    their seed share one validated RunConfig (:meth:`Task.resolved` ``like``): a
    validation takes milliseconds, not negligible beside a compiled run. A rig that does
    not validate is left to :func:`run_task`, which turns it into the task's error
    outcome as usual. The outcomes equal :func:`run_task`'s, task by task.
    """
    rigs: dict[tuple[int, str, str], RigConfig | None] = {}  # id() is stable: ``tasks`` holds every table
    runs: dict[tuple[object, ...], RunConfig] = {}
    out = []
    for t in tasks:
        key = t.rig_key()
        if key not in rigs:
            try:
                rigs[key] = t.resolved_rig()
            except ConfigError:
                rigs[key] = None
        rig = rigs[key]
        if rig is None:
            out.append(run_task(t))
            continue
        rkey = t.run_key()
        try:
            cfg = t.resolved(rig=rig, like=runs.get(rkey))
        except ConfigError as exc:
            out.append(_error_outcome(t, exc))
            continue
        runs.setdefault(rkey, cfg.run)
        out.append(_simulate(t, cfg))
    return out


#: Largest batch sent to one worker at once (progress is reported per finished batch).
MAX_BATCH = 32


def batches(n: int, workers: int) -> list[range]:
    """Split task indices ``0..n-1`` into consecutive batches that shrink towards the end.

    Each batch is a quarter of the tasks still left per worker (at most MAX_BATCH, at
    least 1): guided self-scheduling. Big batches first keep the round trips few; the
    small ones at the end keep a worker from idling while another finishes a long last
    batch (a loaded machine slows workers unevenly; a faulting candidate stops early),
    and the progress bar moves to the end.
    """
    per = 4 * max(1, workers)
    out: list[range] = []
    i = 0
    while i < n:
        size = max(1, min(MAX_BATCH, math.ceil((n - i) / per)))
        out.append(range(i, i + size))
        i += size
    return out


def _warm_worker() -> None:
    """Pool initializer: import the simulation once per worker process, before its first batch."""
    import puncture_rt.run.clocks.lockstep  # noqa: F401  (imports the compiled kernels' modules)


class Runner(Protocol):
    """Runs tasks somewhere and returns their outcomes in task order.

    ``engine`` names where (``local``, ``ray``); ``workers`` is how many tasks run at once.
    """

    engine: str
    workers: int

    def map(self, tasks: Sequence[Task], progress: Progress | None = None) -> list[Outcome]: ...

    def close(self) -> None: ...


class LocalRunner:
    """A process pool on this machine (``workers=1`` runs in this process, for tests).

    Tasks go to the workers in batches (:func:`batches`); the worker processes are started
    once, on the first :meth:`map`, and reused until :meth:`close`.

    Parameters
    ----------
    workers
        Worker processes; None: one per CPU.
    """

    engine = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, workers if workers is not None else (os.cpu_count() or 1))
        self._pool: Executor | None = None
        self.done = 0

    def __enter__(self) -> "LocalRunner":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def map(self, tasks: Sequence[Task], progress: Progress | None = None) -> list[Outcome]:
        """Run ``tasks``; ``progress`` hears after each one (counted over this runner's life)."""
        out: list[Outcome | None] = [None] * len(tasks)
        if self.workers == 1 or len(tasks) == 1:
            for i, t in enumerate(tasks):
                out[i] = run_task(t)
                self._tick(progress)
        else:
            if self._pool is None:  # kept for the runner's life: workers stay warm across map calls
                self._pool = ProcessPoolExecutor(max_workers=self.workers, initializer=_warm_worker)
            futs = {self._pool.submit(run_batch, [tasks[i] for i in b]): b for b in batches(len(tasks), self.workers)}
            for fut in as_completed(futs):
                for i, o in zip(futs[fut], fut.result()):
                    out[i] = o
                    self._tick(progress)
        return [o for o in out if o is not None]

    def _tick(self, progress: Progress | None) -> None:
        self.done += 1
        if progress is not None:
            progress(self.done)

    def close(self) -> None:
        """Shut the pool down."""
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None


def tasks_for(run: Mapping[str, Any], rigs: Iterable[tuple[str, Mapping[str, Any]]], seeds: Iterable[int],
              patch: Mapping[str, float], *, controller: str | None, duration_s: float | None,
              key: int = 0) -> list[Task]:
    """One task per (rig, seed) for one patch."""
    return [Task(run=run, rig=rig, patch=dict(patch), seed=seed, controller=controller, duration_s=duration_s,
                 rig_source=src, key=key) for src, rig in rigs for seed in seeds]

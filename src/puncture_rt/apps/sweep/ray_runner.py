"""Run sweep tasks on a Ray cluster: the same :func:`~puncture_rt.apps.sweep.runner.run_batch`, elsewhere.

Tasks go out in batches, as on the local pool (:func:`~puncture_rt.apps.sweep.runner.batches`,
shrinking towards the end, at most ``MAX_BATCH`` tasks each): one Ray task of a few ms per run would
spend more on scheduling and on (de)serialising the run and rig tables than on the run.
Outcomes come back in task order, equal to the process pool's.

Ray is the optional extra ``ray``. With no address, ``ray.init()`` does what Ray does by
default (the ``RAY_ADDRESS`` cluster if that variable is set, else a new local instance,
shut down again by :meth:`RayRunner.close`); with an address (``auto``, ``host:6379``,
``ray://host:10001``) it joins that cluster and leaves it running. Every node must have
the same puncture-rt installed: tasks carry data, not code.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from puncture_rt.core.errors import SweepEngineError
from puncture_rt.apps.sweep.runner import Outcome, Progress, Task, batches, run_batch


class RayRunner:
    """A :class:`~puncture_rt.apps.sweep.runner.Runner` on Ray (one CPU per batch of tasks).

    Parameters
    ----------
    address
        Cluster to join; None: Ray's default (``RAY_ADDRESS`` or a new local instance).
    workers
        CPUs of a local instance this runner starts (None: all); ignored when joining.
    """

    engine = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise SweepEngineError(engine="ray", reason="ray is not installed "
                                   "(pip install 'puncture-rt[ray]')") from None
        self._ray: Any = ray
        self.address = address
        self._started = False
        self.done = 0
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "configure_logging": False}
            if address is None and workers is not None:
                kwargs["num_cpus"] = workers
            try:
                ray.init(address=address, **kwargs)
            except Exception as exc:  # noqa: BLE001 - ConnectionError, RuntimeError, ValueError...
                raise SweepEngineError(engine="ray", reason=f"cannot start or join the cluster "
                                       f"{address or '(local)'}: {type(exc).__name__}: {exc}") from None
            self._started = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(num_cpus=1)(run_batch)

    def __enter__(self) -> "RayRunner":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def map(self, tasks: Sequence[Task], progress: Progress | None = None) -> list[Outcome]:
        """Run ``tasks`` on the cluster in batches; outcomes in task order.

        ``progress`` hears after each task (counted over this runner's life), a finished
        batch at a time.
        """
        ray = self._ray
        parts = batches(len(tasks), self.workers)
        refs = [self._remote.remote([tasks[i] for i in b]) for b in parts]
        size = {r: len(b) for r, b in zip(refs, parts)}
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for r in ready:
                    for _ in range(size[r]):
                        self.done += 1
                        if progress is not None:
                            progress(self.done)
            out: list[Outcome] = [o for part in ray.get(refs) for o in part]
        except ray.exceptions.RayError as exc:
            for r in pending:
                ray.cancel(r, force=True)
            raise SweepEngineError(engine="ray", reason=f"{type(exc).__name__}: {exc}".splitlines()[0]) from None
        return out

    def close(self) -> None:
        """Shut down the Ray instance if this runner started it."""
        if self._started:
            self._ray.shutdown()
            self._started = False

"""Parallel lockstep simulations: the runners (process pool, Ray) that tune and sweep share, and sweeps."""

from puncture_rt.apps.sweep.runner import LocalRunner, Outcome, Runner, Task, run_task

__all__ = ["LocalRunner", "Outcome", "Runner", "Task", "run_task"]

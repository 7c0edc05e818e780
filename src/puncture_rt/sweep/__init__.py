"""Parallel runs of lockstep simulations (tuning today; parameter sweeps later)."""

from puncture_rt.sweep.runner import LocalRunner, Outcome, Runner, Task, run_task

__all__ = ["LocalRunner", "Outcome", "Runner", "Task", "run_task"]

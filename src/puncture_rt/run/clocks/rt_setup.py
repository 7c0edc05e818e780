"""Best-effort real-time setup of the loop process, each step reported.

Steps, in order: CPU affinity (``os.sched_setaffinity``), SCHED_FIFO
(``os.sched_setscheduler``), ``mlockall(MCL_CURRENT | MCL_FUTURE)`` (libc via ctypes),
and ``gc.freeze()`` + ``gc.disable()``. Each step is tried and its outcome recorded as
``{"step", "ok", "detail"}``; :meth:`RealtimeSetup.undo` restores what can be restored
(scheduler, gc; the affinity and memory lock stay until the process ends or are undone).
With ``require=True`` the first refused step raises
:class:`~puncture_rt.core.errors.RealtimeSetupError`.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from pathlib import Path
from typing import Any

from puncture_rt.config.run import LoopScheduler
from puncture_rt.core.errors import RealtimeSetupError

_MCL_CURRENT = 1
_MCL_FUTURE = 2


def _libc() -> Any:
    name = ctypes.util.find_library("c") or "libc.so.6"
    return ctypes.CDLL(name, use_errno=True)


def rt_runtime_us() -> int | None:
    """``kernel.sched_rt_runtime_us`` (−1: RT throttling off; None: unknown), µs per second."""
    try:
        return int(Path("/proc/sys/kernel/sched_rt_runtime_us").read_text().strip())
    except (OSError, ValueError):
        return None


def spin_budget_ns(busy_wait_ns: int, period_ns: int, fifo: bool) -> int:
    """The busy-wait to use: under SCHED_FIFO with RT throttling on, at most half a period.

    A SCHED_FIFO loop that spins through every period uses 100 % of its CPU, and the
    kernel's RT throttling (``sched_rt_runtime_us`` < 1 s) then stops it for ~50 ms each
    second (measured here: 45–50 ms stalls, ~5 % of the periods missed). Sleeping part
    of each period keeps it under the budget.
    """
    value = rt_runtime_us()
    if fifo and value is not None and value >= 0:
        return min(busy_wait_ns, period_ns // 2)
    return busy_wait_ns


def _throttle_note() -> str:
    value = rt_runtime_us()
    if value is None:
        return ""
    if value < 0:
        return "; RT throttling off"
    return f"; kernel.sched_rt_runtime_us={value} (RT throttling on: busy-wait capped at half a period)"


def loop_steps(scheduler: LoopScheduler) -> tuple[str, ...]:
    """The setup steps of a loop with ``loop.scheduler``: ``other`` never asks for SCHED_FIFO."""
    if LoopScheduler(scheduler) is LoopScheduler.OTHER:
        return tuple(s for s in RealtimeSetup.ALL_STEPS if s != "sched_fifo")
    return RealtimeSetup.ALL_STEPS


class RealtimeSetup:
    """Apply and undo the real-time setup of the current process.

    Parameters
    ----------
    cpu
        CPU to pin to; None: the last CPU the process may use.
    priority
        SCHED_FIFO priority (1–99).
    require
        Raise RealtimeSetupError on the first refused step (after undoing the others).
    steps
        Which steps to try, any of ``affinity``, ``sched_fifo``, ``mlockall``, ``gc``.
    """

    ALL_STEPS = ("affinity", "sched_fifo", "mlockall", "gc")

    def __init__(self, *, cpu: int | None = None, priority: int = 80, require: bool = False,
                 steps: tuple[str, ...] = ALL_STEPS) -> None:
        self.cpu = cpu
        self.priority = priority
        self.require = require
        self.steps = steps
        self.report: list[dict[str, Any]] = []
        self.pinned_cpu: int | None = None
        self._old_sched: tuple[int, int] | None = None
        self._old_affinity: set[int] | None = None
        self._gc_was_enabled = gc.isenabled()
        self._gc_done = False
        self._locked = False

    def _note(self, step: str, ok: bool, detail: str) -> None:
        self.report.append({"step": step, "ok": ok, "detail": detail})
        if not ok and self.require:
            self.undo()
            raise RealtimeSetupError(step=step, reason=detail)

    def apply(self) -> list[dict[str, Any]]:
        """Try each step; return the report (also kept in :attr:`report`)."""
        for step in self.steps:
            getattr(self, f"_{step}")()
        return self.report

    # ------------------------------------------------------------------ steps
    def _affinity(self) -> None:
        if not hasattr(os, "sched_setaffinity"):
            self._note("affinity", False, "os.sched_setaffinity is not available on this platform")
            return
        allowed = os.sched_getaffinity(0)
        cpu = self.cpu if self.cpu is not None else max(allowed)
        if cpu not in allowed:
            self._note("affinity", False, f"CPU {cpu} is not in the allowed set {sorted(allowed)}")
            return
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError as exc:
            self._note("affinity", False, f"sched_setaffinity refused: {exc.strerror or exc}")
            return
        self._old_affinity = allowed
        self.pinned_cpu = cpu
        self._note("affinity", True, f"pinned to CPU {cpu} of {sorted(allowed)}")

    def _sched_fifo(self) -> None:
        if not hasattr(os, "sched_setscheduler"):
            self._note("sched_fifo", False, "os.sched_setscheduler is not available on this platform")
            return
        old = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        except OSError as exc:
            self._note("sched_fifo", False, f"sched_setscheduler(SCHED_FIFO, {self.priority}) refused: "
                                            f"{exc.strerror or exc} (needs CAP_SYS_NICE or an rtprio limit)")
            return
        self._old_sched = old
        self._note("sched_fifo", True, f"SCHED_FIFO priority {self.priority}{_throttle_note()}")

    def _mlockall(self) -> None:
        try:
            libc = _libc()
        except OSError as exc:
            self._note("mlockall", False, f"cannot load libc: {exc}")
            return
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            self._note("mlockall", False, f"mlockall refused: {os.strerror(err)} (RLIMIT_MEMLOCK or CAP_IPC_LOCK)")
            return
        self._locked = True
        self._note("mlockall", True, "MCL_CURRENT | MCL_FUTURE")

    def _gc(self) -> None:
        gc.collect()
        gc.freeze()
        gc.disable()
        self._gc_done = True
        self._note("gc", True, f"gc.freeze() ({gc.get_freeze_count()} objects) and gc.disable()")

    # ------------------------------------------------------------------ undo
    def undo(self) -> None:
        """Restore the scheduler, the gc and the memory lock; keep the CPU affinity restored too."""
        if self._old_sched is not None:
            policy, prio = self._old_sched
            try:
                os.sched_setscheduler(0, policy, os.sched_param(prio))
            except OSError:
                pass  # cannot lower? then it stays; nothing else to do
            self._old_sched = None
        if self._gc_done:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
            self._gc_done = False
        if self._locked:
            _libc().munlockall()
            self._locked = False
        if self._old_affinity is not None:
            try:
                os.sched_setaffinity(0, self._old_affinity)
            except OSError:
                pass  # the old set is no longer allowed; keep the pin
            self._old_affinity = None

    def ok(self, step: str) -> bool:
        """Whether ``step`` succeeded."""
        return any(r["step"] == step and r["ok"] for r in self.report)


def other_cpus(loop_cpu: int | None) -> set[int] | None:
    """CPUs for the I/O process: all allowed except the loop's (None if that leaves none)."""
    if loop_cpu is None or not hasattr(os, "sched_getaffinity"):
        return None
    rest = os.sched_getaffinity(0) - {loop_cpu}
    return rest or None

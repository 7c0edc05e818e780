"""Fault injection from the run config: corrupts measurements or HAL status at set times.

Applied by the loop body between the HAL and the supervisor, so the same faults work on
the simulated rig and on real hardware (where they test the supervisor, not the rig).
"""

from __future__ import annotations

import math

from puncture_rt.config.run import FaultInjection, FaultKind
from puncture_rt.hal.base import Measurement, Status


class FaultInjector:
    """Active-window lookup over a short list of configured faults."""

    __slots__ = ("_faults", "_stuck_f", "enabled")

    def __init__(self, faults: list[FaultInjection]) -> None:
        self._faults = tuple((f.kind, round(f.at_s * 1e9), round((f.at_s + f.duration_s) * 1e9), f.value)
                             for f in faults)
        self._stuck_f: float | None = None
        self.enabled = bool(faults)

    def on_read(self, t_ns: int, m: Measurement, status: Status) -> Status:
        """Corrupt the measurement / status for faults active at t_ns."""
        for kind, t0, t1, value in self._faults:
            if not (t0 <= t_ns < t1):
                if kind is FaultKind.FORCE_STUCK and t_ns >= t1:
                    self._stuck_f = None
                continue
            if kind is FaultKind.FORCE_NAN:
                m.f_uN = math.nan
            elif kind is FaultKind.POSITION_NAN:
                m.x_um = math.nan
            elif kind is FaultKind.POSITION_INVALID:
                m.x_valid = False
            elif kind is FaultKind.FORCE_OFFSET:
                m.f_uN += value
            elif kind is FaultKind.FORCE_STUCK:
                if self._stuck_f is None:
                    self._stuck_f = m.f_uN
                m.f_uN = self._stuck_f
            elif kind is FaultKind.READ_ERROR:
                status = Status.ERROR
        return status

    def write_fails(self, t_ns: int) -> bool:
        """Whether a write-error fault is active."""
        return any(k is FaultKind.WRITE_ERROR and t0 <= t_ns < t1 for k, t0, t1, _ in self._faults)

    def extra_delay_ns(self, t_ns: int) -> int:
        """Injected lateness (``late_tick``, value in ms) for the tick at t_ns."""
        return sum(round(v * 1e6) for k, t0, t1, v in self._faults
                   if k is FaultKind.LATE_TICK and t0 <= t_ns < t1)

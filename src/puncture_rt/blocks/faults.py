"""Fault injection from the run config: the one injector, a kernel over the measurement container.

The tick applies it between the HAL read and the supervisor, on the measurement
container (``hal.base`` ``M_*``), and asks it before each write; so the same faults
work on the simulated rig and on real hardware (where they test the supervisor, not
the rig), on the compiled, interpreted and ahead-of-time paths alike.

The injector's container (:attr:`FaultInjector.table`, ``FT_*``) holds the configured
faults as rows of (kind code, start ns, end ns, value) after a small header; the
``late_tick`` fault is the clock's (a stall, :meth:`FaultInjector.extra_delay_ns`).
"""

from __future__ import annotations

import math

from puncture_rt.config.run import FaultInjection, FaultKind
from puncture_rt.core.compile import jit
from puncture_rt.core.compile.jit import FloatBuf, njit
from puncture_rt.hal.base import M_F_UN, M_X_UM, M_X_VALID

#: kind codes in the table (row field FR_KIND), in FaultKind order
KIND_CODES: dict[FaultKind, int] = {k: i for i, k in enumerate(FaultKind)}
_FORCE_NAN = KIND_CODES[FaultKind.FORCE_NAN]
_POSITION_NAN = KIND_CODES[FaultKind.POSITION_NAN]
_FORCE_STUCK = KIND_CODES[FaultKind.FORCE_STUCK]
_POSITION_INVALID = KIND_CODES[FaultKind.POSITION_INVALID]
_FORCE_OFFSET = KIND_CODES[FaultKind.FORCE_OFFSET]
_READ_ERROR = KIND_CODES[FaultKind.READ_ERROR]
_WRITE_ERROR = KIND_CODES[FaultKind.WRITE_ERROR]

# --- the table: header, then one row per configured fault ---------------------------------
FT_N = 0          #: configured faults (rows)
FT_STUCK_SET = 1  #: 1.0 while a stuck force value is held
FT_STUCK_UN = 2   #: the held force, µN
FT_ROWS = 3       #: first row
FR_KIND = 0       #: kind code (KIND_CODES)
FR_T0_NS = 1      #: active from, ns (whole ns, as a float)
FR_T1_NS = 2      #: active until (excluded), ns
FR_VALUE = 3      #: magnitude: µN (force_offset), ms (late_tick)
FR_SIZE = 4


@njit(inline=True)
def faults_on_read(ft: FloatBuf, t_ns: int, m: FloatBuf, read_status: int) -> int:
    """Corrupt the measurement ``m`` (``M_*``) for the faults active at ``t_ns``; the read's status.

    Returns ``read_status``, or 1 (ERROR) while a ``read_error`` fault is active (the
    measurement is left as read). A stuck force holds the first value read in its
    window, and is forgotten once a stuck window has passed.
    """
    n = int(ft[FT_N])
    for i in range(n):
        r = FT_ROWS + i * FR_SIZE
        kind = int(ft[r + FR_KIND])
        if not (ft[r + FR_T0_NS] <= t_ns < ft[r + FR_T1_NS]):
            if kind == _FORCE_STUCK and t_ns >= ft[r + FR_T1_NS]:
                ft[FT_STUCK_SET] = 0.0
            continue
        if kind == _FORCE_NAN:
            m[M_F_UN] = math.nan
        elif kind == _POSITION_NAN:
            m[M_X_UM] = math.nan
        elif kind == _POSITION_INVALID:
            m[M_X_VALID] = 0.0
        elif kind == _FORCE_OFFSET:
            m[M_F_UN] += ft[r + FR_VALUE]
        elif kind == _FORCE_STUCK:
            if ft[FT_STUCK_SET] == 0.0:
                ft[FT_STUCK_SET] = 1.0
                ft[FT_STUCK_UN] = m[M_F_UN]
            m[M_F_UN] = ft[FT_STUCK_UN]
        elif kind == _READ_ERROR:
            read_status = 1
    return read_status


@njit(inline=True)
def faults_write_fails(ft: FloatBuf, t_ns: int) -> bool:
    """Whether a ``write_error`` fault is active at ``t_ns``: the write must not reach the DAQ."""
    n = int(ft[FT_N])
    for i in range(n):
        r = FT_ROWS + i * FR_SIZE
        if int(ft[r + FR_KIND]) == _WRITE_ERROR and ft[r + FR_T0_NS] <= t_ns < ft[r + FR_T1_NS]:
            return True
    return False


@njit
def write_fails(ft: FloatBuf, t_ns: int) -> bool:
    """:func:`faults_write_fails` for a call from Python (the body's deactivate and its exception paths)."""
    return faults_write_fails(ft, t_ns)


@njit
def apply_on_read(ft: FloatBuf, t_ns: int, m: FloatBuf, read_status: int) -> int:
    """:func:`faults_on_read` for a call from Python (tests, tools)."""
    return faults_on_read(ft, t_ns, m, read_status)


class FaultInjector:
    """The configured faults as the table the tick's kernels read.

    Parameters
    ----------
    faults
        The run's ``[[faults]]`` (empty: off).

    Attributes
    ----------
    table
        The kernels' container (``FT_*``, rows of ``FR_*``); made in the current arena.
    enabled
        Any fault configured.
    """

    __slots__ = ("_late", "table", "enabled")

    def __init__(self, faults: list[FaultInjection]) -> None:
        rows: list[float] = [float(len(faults)), 0.0, 0.0]
        for f in faults:
            rows += [float(KIND_CODES[f.kind]), float(round(f.at_s * 1e9)),
                     float(round((f.at_s + f.duration_s) * 1e9)), float(f.value)]
        self.table: FloatBuf = jit.floats(rows)
        self._late = tuple((round(f.at_s * 1e9), round((f.at_s + f.duration_s) * 1e9), f.value)
                           for f in faults if f.kind is FaultKind.LATE_TICK)
        self.enabled = bool(faults)

    def write_fails(self, t_ns: int) -> bool:
        """Whether a write-error fault is active at ``t_ns``."""
        return bool(write_fails(self.table, t_ns))

    def extra_delay_ns(self, t_ns: int) -> int:
        """Injected lateness (``late_tick``, value in ms) for the tick at ``t_ns``, ns: the clock's stall."""
        return sum(round(v * 1e6) for t0, t1, v in self._late if t0 <= t_ns < t1)

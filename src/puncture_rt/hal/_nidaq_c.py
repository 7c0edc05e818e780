"""The DAQmx C calls that nidaqmx-python does not wrap, made through nidaqmx's own library loader.

``DAQmxWaitForNextSampleClock`` and the real-time properties (``DAQmxSetRealTimeAttribute``)
are in NIDAQmx.h but not in nidaqmx-python (checked up to 1.7). They are called through
``nidaqmx._lib.lib_importer`` with ``argtypes`` declared the way nidaqmx's generated
``LibraryInterpreter`` declares its own calls (``windll`` for fixed, ``cdll`` for variadic
functions), and errors go through the task's interpreter (``check_for_error``). Private
to :mod:`puncture_rt.hal.nidaq`.
"""

from __future__ import annotations

import ctypes
import importlib
import threading
from typing import Any

from puncture_rt.config.rig import WaitMode

# Attribute ids and enum values, from NI's code-generation metadata in nidaqmx-python
# (src/codegen/metadata/attributes.py and enums.py, commit cbba5023): RealTime group and
# the enums the attributes declare. Only these values are valid; DAQmx refuses any other
# with -200077 at open.
RT_NUM_OF_WARMUP_ITERS = 0x22ED            # uInt32
RT_CONV_LATE_ERRORS_TO_WARNINGS = 0x22EE   # bool32
RT_WAIT_FOR_NEXT_SAMP_CLK_WAIT_MODE = 0x22EF  # int32, enum WaitMode3
#: enum WaitMode3 (the wait-mode attribute's enum): WAIT_FOR_INTERRUPT, POLL, nothing else
WAIT_MODE_VALUE = {WaitMode.WAIT_FOR_INTERRUPT: 12523, WaitMode.POLL: 12524}
#: DAQmx "missed sample clock" status: 209802 (warning, after conversion), −209802/−209803 (errors)
LATE_CODES = frozenset({209802, -209802, -209803})
HWTSP = 12522  # AcquisitionType.HW_TIMED_SINGLE_POINT
#: enum InputTermCfg (AI terminal configuration): RSE, NRSE, DIFF, PSEUDO_DIFF
TERM_RSE, TERM_NRSE, TERM_DIFF, TERM_PSEUDO_DIFF = 10083, 10078, 10106, 12529
#: ProductCategory values the backend names
CATEGORY_X_SERIES, CATEGORY_M_SERIES, CATEGORY_USB = 15858, 14643, 14646

# our own lock: nidaqmx names the per-function one ``arglock`` (1.0) or ``arg_lock`` (1.7)
_ARGTYPES_LOCK = threading.Lock()


class ClockWait:
    """``DAQmxWaitForNextSampleClock(TaskHandle, float64 timeout, bool32 *isLate)`` via nidaqmx's loader.

    nidaqmx-python wraps neither this call nor the real-time properties, so both go
    through ``nidaqmx._lib.lib_importer`` with ``argtypes`` declared as the generated
    interpreter declares its own calls. ``__call__`` returns the DAQmx status code and
    leaves ``isLate`` in :attr:`is_late`; it allocates nothing.
    """

    __slots__ = ("_fn", "_handle", "_timeout", "_late", "_late_p")

    def __init__(self, task: Any, timeout_s: float) -> None:
        lib = importlib.import_module("nidaqmx._lib")
        fn = lib.lib_importer.windll.DAQmxWaitForNextSampleClock
        with _ARGTYPES_LOCK:
            if fn.argtypes is None:
                fn.argtypes = [lib.lib_importer.task_handle, ctypes.c_double, ctypes.POINTER(lib.c_bool32)]
        self._fn = fn
        self._handle = task._handle
        self._timeout = float(timeout_s)
        self._late = lib.c_bool32()
        self._late_p = ctypes.pointer(self._late)

    @property
    def is_late(self) -> bool:
        """``isLate`` of the last call."""
        return bool(self._late.value)

    def __call__(self) -> int:
        return int(self._fn(self._handle, self._timeout, self._late_p))


def set_real_time(task: Any, attribute: int, value: ctypes._SimpleCData) -> None:
    """``DAQmxSetRealTimeAttribute(task, attribute, value)`` (variadic), checked like nidaqmx's own setters."""
    lib = importlib.import_module("nidaqmx._lib")
    fn = lib.lib_importer.cdll.DAQmxSetRealTimeAttribute
    with _ARGTYPES_LOCK:
        if fn.argtypes is None:
            fn.argtypes = [lib.lib_importer.task_handle, ctypes.c_int32]
    task._interpreter.check_for_error(fn(task._handle, attribute, value))


#: WatchdogControlAction.RESET_TIMER, DAQmx_Val_GroupByChannel (NI's metadata)
WDT_RESET_TIMER = 0
GROUP_BY_CHANNEL = 0


class WatchdogReset:
    """``DAQmxControlWatchdogTask(task, RESET_TIMER)`` through nidaqmx's loader, once per tick.

    Declared as nidaqmx's generated interpreter declares it; ``__call__`` returns the DAQmx
    status code (negative: error) and allocates nothing, without the interpreter's
    per-call error formatting (the backend asks the device when a reset fails).
    """

    __slots__ = ("_fn", "_handle")

    def __init__(self, watchdog_task: Any) -> None:
        lib = importlib.import_module("nidaqmx._lib")
        fn = lib.lib_importer.windll.DAQmxControlWatchdogTask
        with _ARGTYPES_LOCK:
            if fn.argtypes is None:
                fn.argtypes = [lib.lib_importer.task_handle, ctypes.c_int]
        self._fn = fn
        self._handle = watchdog_task._handle

    def __call__(self) -> int:
        return int(self._fn(self._handle, WDT_RESET_TIMER))


class LineWrite:
    """``DAQmxWriteDigitalLines`` of one sample on a one-line, started DO task (the heartbeat), per tick.

    Preallocated data, ``written`` and arguments, declared as nidaqmx's interpreter declares
    the call; ``__call__(level)`` returns the DAQmx status code.
    """

    __slots__ = ("_fn", "_handle", "_timeout", "_false", "_data", "_written", "_written_p")

    def __init__(self, task: Any, timeout_s: float) -> None:
        import numpy as np

        lib = importlib.import_module("nidaqmx._lib")
        fn = lib.lib_importer.windll.DAQmxWriteDigitalLines
        with _ARGTYPES_LOCK:
            if fn.argtypes is None:
                fn.argtypes = [lib.lib_importer.task_handle, ctypes.c_int, lib.c_bool32, ctypes.c_double,
                               ctypes.c_int, lib.wrapped_ndpointer(dtype=bool, flags=("C")),
                               ctypes.POINTER(ctypes.c_int), ctypes.POINTER(lib.c_bool32)]
        self._fn = fn
        self._handle = task._handle
        self._timeout = float(timeout_s)
        self._false = lib.c_bool32(False)
        self._data = np.zeros(1, dtype=bool)
        self._written = ctypes.c_int()
        self._written_p = ctypes.pointer(self._written)

    def __call__(self, level: bool) -> int:
        self._data[0] = level
        return int(self._fn(self._handle, 1, self._false, self._timeout, GROUP_BY_CHANNEL, self._data,
                            self._written_p, None))

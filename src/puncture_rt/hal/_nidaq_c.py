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

# NIDAQmx.h attribute ids and values for the calls nidaqmx-python does not wrap.
RT_CONV_LATE_ERRORS_TO_WARNINGS = 0x22EE
RT_WAIT_FOR_NEXT_SAMP_CLK_WAIT_MODE = 0x22EF
RT_REPORT_MISSED_SAMP = 0x2319
WAIT_MODE_VALUE = {WaitMode.WAIT_FOR_INTERRUPT: 12523, WaitMode.POLL: 12524, WaitMode.YIELD: 12525,
                   WaitMode.SLEEP: 12547}
#: DAQmx "missed sample clock" status: 209802 (warning, after conversion), −209802/−209803 (errors)
LATE_CODES = frozenset({209802, -209802, -209803})
HWTSP = 12522  # DAQmx_Val_HWTimedSinglePoint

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

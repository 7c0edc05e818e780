"""A stub of the NI-DAQmx C library under the real ``nidaqmx`` Python layer, for hardware-less tests.

The real package (``Task``, ``Timing``, stream readers and writers, ``WatchdogTask`` and the
generated ``LibraryInterpreter``) runs unchanged; only the C functions it loads through
``nidaqmx._lib.lib_importer`` are replaced. Every C function here has its NIDAQmx.h
prototype; a call is refused (``StubLib.violations`` and a ``ctypes.ArgumentError``, as
ctypes would raise) when the caller did not declare ``argtypes`` matching it, passed the
wrong number of arguments, or an argument that does not convert to the declared type.
Calling a function that is not modelled raises ``DaqFunctionNotSupportedError`` from
nidaqmx's own importer, and an attribute id that is not modelled is a violation.

The device model is a PCIe-6321-like X-series board (or a USB-6361 without HWTSP):

* the AI sample clock runs in *virtual time*: each ``DAQmxWaitForNextSampleClock`` takes
  the next edge; :meth:`StubLib.late` makes a chosen wait find ``n`` edges already passed
  (``isLate``; status 209802 when ConvertLateErrorsToWarnings is on, −209802/−209803
  otherwise);
* an HWTSP AO write is latched at the next AI clock edge; an on-demand write is output at
  once; a cleared task leaves the output where it was; :attr:`StubLib.ao` is what the
  amplifier sees, :attr:`StubLib.ao_log` every change with its edge;
* the watchdog expires when not reset for its timeout in virtual time and drives its DO
  lines to their expiration states (:meth:`StubLib.advance` lets time pass with nobody
  calling, as after a kill).

Status codes are DAQmx's own (``nidaqmx.error_codes``). What the real driver does beyond
these rules (exact timing, which code every misuse returns) is not modelled.
"""

from __future__ import annotations

import ctypes
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# --------------------------------------------------------------------------- C types
_K: dict[str, Any] = {}


def _kinds() -> dict[str, Any]:
    if not _K:
        from nidaqmx._lib import CtypesByteString, c_bool32

        _K.update({"task": ctypes.c_void_p, "str": CtypesByteString, "i32": ctypes.c_int32, "u32": ctypes.c_uint32,
                   "u64": ctypes.c_uint64, "f64": ctypes.c_double, "bool32": c_bool32, "char*": ctypes.c_char_p,
                   "*i32": ctypes.POINTER(ctypes.c_int32), "*u32": ctypes.POINTER(ctypes.c_uint32),
                   "*bool32": ctypes.POINTER(c_bool32), "*task": ctypes.POINTER(ctypes.c_void_p),
                   "*f64": ctypes.POINTER(ctypes.c_double)})
    return _K


_ARRAY_DTYPES = {"f64[]": np.float64, "bool[]": np.bool_, "i32[]": np.int32}


def _matches(kind: str, argtype: Any) -> bool:
    if kind in _ARRAY_DTYPES:
        dt = getattr(argtype, "_dtype_", None)
        return dt is not None and np.dtype(dt) == np.dtype(_ARRAY_DTYPES[kind])
    return argtype is _kinds()[kind]


#: NIDAQmx.h prototypes (fixed part; "..." marks the variadic attribute functions)
PROTOTYPES: dict[str, tuple[str, ...]] = {
    "DAQmxSetRuntimeEnvironment": ("str", "str", "str", "str"),
    "DAQmxGetSystemInfoAttribute": ("i32", "..."),
    "DAQmxGetDeviceAttribute": ("str", "i32", "..."),
    "DAQmxGetTaskAttribute": ("task", "i32", "..."),
    "DAQmxGetChanAttribute": ("task", "str", "i32", "..."),
    "DAQmxGetTimingAttribute": ("task", "i32", "..."),
    "DAQmxGetReadAttribute": ("task", "i32", "..."),
    "DAQmxSetRealTimeAttribute": ("task", "i32", "..."),
    "DAQmxCreateTask": ("str", "*task"),
    "DAQmxCreateAIVoltageChan": ("task", "str", "str", "i32", "f64", "f64", "i32", "str"),
    "DAQmxCreateAOVoltageChan": ("task", "str", "str", "f64", "f64", "i32", "str"),
    "DAQmxCreateDIChan": ("task", "str", "str", "i32"),
    "DAQmxCreateDOChan": ("task", "str", "str", "i32"),
    "DAQmxCfgSampClkTiming": ("task", "str", "f64", "i32", "i32", "u64"),
    "DAQmxTaskControl": ("task", "i32"),
    "DAQmxStartTask": ("task",),
    "DAQmxStopTask": ("task",),
    "DAQmxClearTask": ("task",),
    "DAQmxWaitForNextSampleClock": ("task", "f64", "*bool32"),
    "DAQmxReadAnalogF64": ("task", "i32", "f64", "i32", "f64[]", "u32", "*i32", "*bool32"),
    "DAQmxReadDigitalLines": ("task", "i32", "f64", "i32", "bool[]", "u32", "*i32", "*i32", "*bool32"),
    "DAQmxWriteAnalogScalarF64": ("task", "bool32", "f64", "f64", "*bool32"),
    # const uInt8 writeArray[]: nidaqmx passes a numpy bool array, one byte per line like uInt8
    "DAQmxWriteDigitalLines": ("task", "i32", "bool32", "f64", "i32", "bool[]", "*i32", "*bool32"),
    "DAQmxCreateWatchdogTimerTaskEx": ("str", "str", "*task", "f64"),
    "DAQmxCfgWatchdogDOExpirStates": ("task", "str", "i32[]", "u32"),
    "DAQmxControlWatchdogTask": ("task", "i32"),
    "DAQmxGetExtendedErrorInfo": ("char*", "u32"),
    "DAQmxGetErrorString": ("i32", "char*", "u32"),
}

# attribute ids (NIDAQmx.h) the model answers, with their C type
_SYS_ATTRS = {0x1272: "u32", 0x1923: "u32", 0x2F22: "u32", 0x193B: "str"}
_DEV_ATTRS = {0x2FDC: "i32[]", 0x2FDD: "i32[]", 0x0631: "str", 0x29A9: "i32"}
_TASK_ATTRS = {0x1276: "str", 0x1273: "str", 0x2181: "u32"}
_CHAN_ATTRS = {0x187F: "i32"}
_TIMING_ATTRS = {0x1344: "f64", 0x2F1B: "str"}
_READ_ATTRS = {0x192A: "u64"}
_RT_ATTRS = {0x22EE: "bool32", 0x2319: "bool32", 0x22EF: "i32"}

# DAQmx constants used by the model
HWTSP = 12522
TASK_COMMIT = 3
_CHAN_TYPE = {"ai": 10100, "ao": 10102, "di": 10151, "do": 10153}
_LEVEL_HIGH, _LEVEL_LOW = 10192, 10214
_WDT_RESET = 0


def _code(name: str) -> int:
    from nidaqmx.error_codes import DAQmxErrors, DAQmxWarnings

    if name.startswith("W:"):
        return int(DAQmxWarnings[name[2:]].value)
    return int(DAQmxErrors[name].value)


@dataclass
class StubDevice:
    """A device in the stub's NI MAX."""

    name: str = "Dev1"
    product_type: str = "PCIe-6321"
    category: int = 15858  # X Series DAQ
    hwtsp: bool = True
    n_ai: int = 16
    n_ao: int = 2
    n_lines: int = 24


@dataclass
class _Task:
    handle: int
    name: str
    kind: str = ""  # ai, ao, di, do, wdt
    chans: list[str] = field(default_factory=list)
    config: list[tuple[Any, ...]] = field(default_factory=list)  # per channel: (terminal, min, max) as passed
    timed: bool = False
    rate: float = 0.0
    source: str = ""
    mode: int = 0
    rt: dict[int, int] = field(default_factory=dict)
    committed: bool = False
    started: bool = False
    pending: float | None = None
    written: bool = False
    pending_since: float = 0.0
    wdt_timeout_s: float = 0.0
    wdt_states: dict[str, int] = field(default_factory=dict)
    wdt_last_reset: int = 0


class _CFunc:
    """One stub C function: prototype check, then the model's implementation."""

    def __init__(self, lib: StubLib, name: str, impl: Callable[..., int]) -> None:
        self.lib = lib
        self.name = name
        self.impl = impl
        self.argtypes: Any = None
        self.restype: Any = ctypes.c_int32

    def __call__(self, *args: Any) -> int:
        lib = self.lib
        proto = PROTOTYPES[self.name]
        fixed = [k for k in proto if k != "..."]
        problem = ""
        if self.argtypes is None:
            problem = "argtypes not declared"
        elif len(self.argtypes) != len(fixed) or not all(_matches(k, t) for k, t in zip(fixed, self.argtypes)):
            problem = f"argtypes {self.argtypes} do not match {proto}"
        elif "..." not in proto and len(args) != len(fixed):
            problem = f"{len(args)} arguments for {len(fixed)}"
        elif len(args) < len(fixed):
            problem = f"{len(args)} arguments, prototype has {len(fixed)} fixed"
        else:
            for i, (t, a) in enumerate(zip(self.argtypes, args)):
                try:
                    t.from_param(a)
                except Exception as exc:  # noqa: BLE001 - ctypes raises TypeError/ArgumentError
                    problem = f"argument {i + 1} ({a!r}) does not convert to {t}: {exc}"
                    break
        lib.calls.append(self.name)
        if problem:
            lib.violations.append(f"{self.name}: {problem}")
            raise ctypes.ArgumentError(f"{self.name}: {problem}")
        inj = lib._inject.pop(self.name, None)
        if inj is not None:
            if isinstance(inj, BaseException):
                raise inj
            lib._last_error = (inj, f"injected failure of {self.name}")
            return inj
        return self.impl(*args)


def _out(arg: Any) -> Any:
    """The ctypes object an output argument (byref or pointer) refers to."""
    obj = getattr(arg, "_obj", None)
    return obj if obj is not None else arg.contents


def _hval(h: Any) -> int:
    return int(h.value if isinstance(h, ctypes.c_void_p) else h or 0)


class StubLib:
    """The stub library: attribute access gives the stub C functions (see the module doc).

    Parameters
    ----------
    devices
        Devices present (default: one PCIe-6321 ``Dev1``).
    ai
        ``ai(physical_channel, edge, ao_outputs) -> volts`` for each AI read.
    """

    def __init__(self, devices: list[StubDevice] | None = None,
                 ai: Callable[[str, int, dict[str, float]], float] | None = None) -> None:
        self.devices = {d.name: d for d in (devices if devices is not None else [StubDevice()])}
        self.ai_fn = ai or (lambda ch, edge, ao: 0.0)
        self.calls: list[str] = []
        self.violations: list[str] = []
        self.tasks: dict[int, _Task] = {}
        self.ao: dict[str, float] = {}
        self.ao_log: list[tuple[int, str, float]] = []
        self.lines: dict[str, bool] = {}
        self.line_log: list[tuple[int, str, bool]] = []
        self.di: dict[str, bool] = {}
        self.edge = 0          # AI sample clock edges since the AI task started
        self.period_s = 0.0
        self.clock_running = False
        self.expired = False
        self._late: dict[int, int] = {}
        self._inject: dict[str, Any] = {}
        self._next = 0x1000
        self._last_error: tuple[int, str] = (0, "")
        self._funcs: dict[str, _CFunc] = {}

    # ------------------------------------------------------------------ test controls
    def late(self, wait_index: int, missed: int) -> None:
        """Make the wait that would take edge ``wait_index`` (1-based) find ``missed`` edges passed."""
        self._late[wait_index] = missed

    def fail_next(self, function: str, code_or_exc: int | BaseException) -> None:
        """The next call of ``function`` returns ``code`` (or raises the exception)."""
        self._inject[function] = code_or_exc

    def advance(self, seconds: float) -> None:
        """Let virtual time pass with nobody calling (a hung or killed process)."""
        n = int(round(seconds / self.period_s)) if self.period_s else 0
        for _ in range(n):
            self._tick_edge()

    def task_names(self) -> list[str]:
        """Names of the tasks still open (not cleared)."""
        return [t.name for t in self.tasks.values()]

    # ------------------------------------------------------------------ loader protocol
    def __getattr__(self, name: str) -> _CFunc:
        if not name.startswith("DAQmx") or name not in PROTOTYPES:
            raise AttributeError(name)
        fn = self._funcs.get(name)
        if fn is None:
            fn = _CFunc(self, name, getattr(self, "_" + name[5:]))
            self._funcs[name] = fn
            setattr(self, name, fn)  # later look-ups are plain attributes, as on a ctypes CDLL
        return fn

    # ------------------------------------------------------------------ model helpers
    def _err(self, name: str, detail: str) -> int:
        code = _code(name)
        self._last_error = (code, detail)
        return code

    def _task(self, h: Any) -> _Task | None:
        return self.tasks.get(_hval(h))

    def _set_ao(self, ch: str, v: float) -> None:
        if self.ao.get(ch) != v:
            self.ao[ch] = v
            self.ao_log.append((self.edge, ch, v))

    def _set_line(self, ch: str, v: bool) -> None:
        if self.lines.get(ch) != v:
            self.lines[ch] = v
            self.line_log.append((self.edge, ch, v))

    def _tick_edge(self) -> None:
        """One AI sample clock edge: HWTSP AO tasks latch their pending value; the watchdog ages."""
        if not self.clock_running:
            return
        self.edge += 1
        for t in self.tasks.values():
            if t.kind == "ao" and t.timed and t.started and t.pending is not None:
                for ch in t.chans:
                    self._set_ao(ch, t.pending)
                t.pending = None
            if t.kind == "wdt" and t.started and not self.expired:
                if (self.edge - t.wdt_last_reset) * self.period_s > t.wdt_timeout_s:
                    self.expired = True
                    for ch, st in t.wdt_states.items():
                        self._set_line(ch, st == _LEVEL_HIGH)

    def _device_of(self, phys: str) -> StubDevice | None:
        return self.devices.get(phys.lstrip("/").split("/", 1)[0])

    def _valid_chan(self, kind: str, phys: str) -> bool:
        dev = self._device_of(phys)
        if dev is None or "/" not in phys:
            return False
        local = phys.split("/", 1)[1]
        if kind in ("ai", "ao"):
            n = dev.n_ai if kind == "ai" else dev.n_ao
            return local.startswith(kind) and local[2:].isdigit() and int(local[2:]) < n
        parts = local.split("/")
        return (len(parts) == 2 and parts[0] == "port0" and parts[1].startswith("line")
                and parts[1][4:].isdigit() and int(parts[1][4:]) < dev.n_lines)

    @staticmethod
    def _put(kind: str, value: Any, args: tuple[Any, ...]) -> int:
        """Answer a variadic getter with ``value`` of C type ``kind``; returns the status/size."""
        if kind == "str":
            buf, size = args[0], int(args[1])
            data = str(value).encode()
            if size == 0:
                return len(data) + 1
            ctypes.memmove(buf, data + b"\0", min(size, len(data) + 1))
            return 0
        if kind == "i32[]":
            ptr, size = args[0], int(args[1])
            vals = list(value)
            if size == 0:
                return len(vals)
            arr = (ctypes.c_int32 * size).from_address(int(ptr.value))
            for i, v in enumerate(vals[:size]):
                arr[i] = int(v)
            return 0
        _out(args[0]).value = value
        return 0

    def _getter(self, table: dict[int, str], attr: int, value_fn: Callable[[], Any], what: str,
                args: tuple[Any, ...]) -> int:
        kind = table.get(int(attr))
        if kind is None:
            self.violations.append(f"{what}: attribute 0x{int(attr):X} is not modelled")
            return self._err("ATTR_NOT_SUPPORTED", f"{what} 0x{int(attr):X}")
        expected = {"str": 2, "i32[]": 2}.get(kind, 1)
        if len(args) != expected:
            self.violations.append(f"{what} 0x{int(attr):X}: {len(args)} variadic arguments for {kind}")
            return self._err("ATTR_NOT_SUPPORTED", what)
        if expected == 1:
            target = _out(args[0])
            if type(target) is not _kinds()[kind]:
                self.violations.append(f"{what} 0x{int(attr):X}: {type(target).__name__} for {kind}")
                return self._err("ATTR_NOT_SUPPORTED", what)
        return self._put(kind, value_fn(), args)

    # ------------------------------------------------------------------ C functions
    def _SetRuntimeEnvironment(self, *_a: Any) -> int:
        return 0

    def _GetSystemInfoAttribute(self, attr: int, *args: Any) -> int:
        vals = {0x1272: 23, 0x1923: 5, 0x2F22: 0, 0x193B: ", ".join(self.devices)}
        return self._getter(_SYS_ATTRS, attr, lambda: vals[int(attr)], "system", args)

    def _GetDeviceAttribute(self, dev_name: Any, attr: int, *args: Any) -> int:
        dev = self.devices.get(dev_name.decode() if isinstance(dev_name, bytes) else str(dev_name))
        if dev is None:
            return self._err("INVALID_DEVICE_ID", f"device {dev_name!r}")
        modes = [10178, 10123] + ([HWTSP] if dev.hwtsp else [])  # finite, continuous (+ HWTSP)
        vals = {0x2FDC: modes, 0x2FDD: modes, 0x0631: dev.product_type, 0x29A9: dev.category}
        return self._getter(_DEV_ATTRS, attr, lambda: vals[int(attr)], "device", args)

    def _GetTaskAttribute(self, h: Any, attr: int, *args: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "task attribute")
        vals = {0x1276: t.name, 0x1273: ", ".join(t.chans), 0x2181: len(t.chans)}
        return self._getter(_TASK_ATTRS, attr, lambda: vals[int(attr)], "task", args)

    def _GetChanAttribute(self, h: Any, chan: Any, attr: int, *args: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "channel attribute")
        return self._getter(_CHAN_ATTRS, attr, lambda: _CHAN_TYPE[t.kind], "channel", args)

    def _GetTimingAttribute(self, h: Any, attr: int, *args: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "timing attribute")
        dev = self._device_of(t.chans[0]) if t.chans else None
        vals = {0x1344: t.rate, 0x2F1B: f"/{dev.name if dev else '?'}/{t.kind}/SampleClock"}
        return self._getter(_TIMING_ATTRS, attr, lambda: vals[int(attr)], "timing", args)

    def _GetReadAttribute(self, h: Any, attr: int, *args: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "read attribute")
        return self._getter(_READ_ATTRS, attr, lambda: self.edge, "read", args)

    def _SetRealTimeAttribute(self, h: Any, attr: int, *args: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "real-time attribute")
        kind = _RT_ATTRS.get(int(attr))
        if kind is None or len(args) != 1 or type(args[0]) is not _kinds()[kind]:
            self.violations.append(f"real-time 0x{int(attr):X}: {args!r} is not one {kind}")
            return self._err("ATTR_NOT_SUPPORTED", "real-time attribute")
        t.rt[int(attr)] = int(args[0].value)
        return 0

    def _CreateTask(self, name: Any, out: Any) -> int:
        h = self._next
        self._next += 0x10
        text = name.decode() if isinstance(name, bytes) else str(name)
        if any(t.name == text for t in self.tasks.values()):
            return self._err("DUPLICATE_TASK", text)
        self.tasks[h] = _Task(h, text or f"_unnamedTask<{h:X}>")
        _out(out).value = h
        return 0

    def _add_chan(self, h: Any, kind: str, phys: Any, *config: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", f"create {kind} channel")
        ch = phys.decode() if isinstance(phys, bytes) else str(phys)
        if not self._valid_chan(kind, ch):
            return self._err("PHYSICAL_CHAN_DOES_NOT_EXIST", ch)
        t.kind = kind
        t.chans.append(ch)
        t.config.append(config)
        return 0

    def _CreateAIVoltageChan(self, h: Any, phys: Any, _n: Any, _term: int, lo: float, hi: float, _u: int,
                             _s: Any) -> int:
        return self._add_chan(h, "ai", phys, int(_term), float(lo), float(hi))

    def _CreateAOVoltageChan(self, h: Any, phys: Any, _n: Any, lo: float, hi: float, _u: int, _s: Any) -> int:
        return self._add_chan(h, "ao", phys, float(lo), float(hi))

    def _CreateDIChan(self, h: Any, lines: Any, _n: Any, _g: int) -> int:
        return self._add_chan(h, "di", lines)

    def _CreateDOChan(self, h: Any, lines: Any, _n: Any, _g: int) -> int:
        return self._add_chan(h, "do", lines)

    def _CfgSampClkTiming(self, h: Any, source: Any, rate: float, _edge: int, mode: int, _n: int) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "timing")
        t.timed = True
        t.rate = 1e8 / round(1e8 / float(rate))  # 100 MHz timebase divider
        t.source = source.decode() if isinstance(source, bytes) else str(source or "")
        t.mode = int(mode)
        return 0

    def _commit(self, t: _Task) -> int:
        if t.timed and t.mode == HWTSP:
            dev = self._device_of(t.chans[0]) if t.chans else None
            if dev is not None and not dev.hwtsp:
                return self._err("DEVICE_DOES_NOT_SUPPORT_HWTSP", f"{dev.name} ({dev.product_type})")
        if t.kind == "ao" and t.timed and t.source:
            src = t.source.strip("/").split("/")
            if len(src) != 3 or src[0] not in self.devices or src[1:] != ["ai", "SampleClock"]:
                return self._err("INVALID_TERM", t.source)
        t.committed = True
        return 0

    def _TaskControl(self, h: Any, action: int) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "task control")
        return self._commit(t) if int(action) == TASK_COMMIT else 0

    def _StartTask(self, h: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "start")
        if t.kind == "wdt":
            t.started = True
            t.wdt_last_reset = self.edge
            return 0
        code = self._commit(t)
        if code:
            return code
        if t.kind == "ao" and t.timed and t.mode == HWTSP and not t.written:
            return self._err("AO_CALL_WRITE_BEFORE_START_FOR_SAMP_CLK_TIMING_TYPE", t.name)
        t.started = True
        if t.kind == "ai" and t.timed:
            self.clock_running = True
            self.period_s = 1.0 / t.rate
        return 0

    def _latch_if_a_clock_passed(self, t: _Task) -> None:
        """A stop or clear of an HWTSP AO task: if the AI clock ran for a period in real time since
        the write, an edge latched it (the stub's edges otherwise advance only on waits)."""
        if (t.kind == "ao" and t.started and t.pending is not None and self.clock_running
                and time.monotonic() - t.pending_since >= self.period_s):
            for ch in t.chans:
                self._set_ao(ch, t.pending)
            t.pending = None

    def _StopTask(self, h: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "stop")
        self._latch_if_a_clock_passed(t)
        t.started = False
        if t.kind == "ai" and t.timed:
            self.clock_running = False
        return 0

    def _ClearTask(self, h: Any) -> int:
        t = self.tasks.pop(_hval(h), None)
        if t is None:
            return self._err("INVALID_TASK", "clear")
        self._latch_if_a_clock_passed(t)
        if t.kind == "ai" and t.timed:
            self.clock_running = False
        return 0

    def _WaitForNextSampleClock(self, h: Any, timeout: float, is_late: Any) -> int:
        t = self._task(h)
        _out(is_late).value = False
        if t is None:
            return self._err("INVALID_TASK", "wait")
        if not (t.kind == "ai" and t.timed and t.mode == HWTSP):
            return self._err("CANNOT_PERFORM_OP_WHEN_TASK_NOT_RUNNING", "wait: not an HWTSP AI task")
        if not t.started:
            return self._err("CANNOT_PERFORM_OP_WHEN_TASK_NOT_RUNNING", "wait: task not started")
        missed = self._late.pop(self.edge + 1, 0)
        for _ in range(missed + 1):
            self._tick_edge()
        if not missed:
            return 0
        _out(is_late).value = True
        if t.rt.get(0x22EE):
            return _code("W:WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK")
        name = ("WAIT_FOR_NEXT_SAMP_CLK_DETECTED_3_OR_MORE_SAMP_CLKS" if missed >= 3
                else "WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK")
        return self._err(name, f"{missed} sample clocks missed")

    def _ReadAnalogF64(self, h: Any, n: int, timeout: float, fill: int, arr: Any, size: int, read: Any,
                       _r: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "read")
        if t.kind != "ai":
            return self._err("READ_NO_INPUT_CHANS_IN_TASK", t.name)
        if int(n) * len(t.chans) > int(size):
            return self._err("READ_BUFFER_TOO_SMALL", t.name)
        if not t.started:
            return self._err("CANNOT_READ_WHEN_AUTO_START_FALSE_HW_TIMED_SINGLE_PT_AND_TASK_NOT_RUNNING", t.name)
        for i, ch in enumerate(t.chans):
            arr[i] = self.ai_fn(ch, self.edge, dict(self.ao))
        _out(read).value = int(n)
        return 0

    def _ReadDigitalLines(self, h: Any, n: int, timeout: float, fill: int, arr: Any, size: int, read: Any,
                          nbytes: Any, _r: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "read lines")
        if t.kind != "di":
            return self._err("READ_NO_INPUT_CHANS_IN_TASK", t.name)
        if not t.started:
            return self._err("CANNOT_READ_WHEN_AUTO_START_FALSE_ON_DEMAND_AND_TASK_NOT_RUNNING", t.name)
        for i, ch in enumerate(t.chans[: int(size)]):
            arr[i] = self.di.get(ch, False)
        _out(read).value = int(n)
        _out(nbytes).value = len(t.chans)
        return 0

    def _WriteAnalogScalarF64(self, h: Any, auto_start: Any, timeout: float, value: float, _r: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "write")
        if t.kind != "ao":
            return self._err("WRITE_NO_OUTPUT_CHANS_IN_TASK", t.name)
        v = float(value)
        if not math.isfinite(v):
            return self._err("INVALID_ATTRIBUTE_VALUE", "non-finite AO value")
        t.written = True
        if t.timed:
            t.pending_since = time.monotonic()
            t.pending = v  # latched at the next AI clock edge (HWTSP)
            return 0
        if not t.started and not bool(auto_start):
            return self._err("CANNOT_WRITE_WHEN_AUTO_START_FALSE_AND_TASK_NOT_RUNNING", t.name)
        for ch in t.chans:
            self._set_ao(ch, v)  # on demand: at once
        return 0

    def _WriteDigitalLines(self, h: Any, n: int, auto_start: Any, timeout: float, layout: int, arr: Any,
                           written: Any, _r: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "write lines")
        if t.kind != "do":
            return self._err("WRITE_NO_OUTPUT_CHANS_IN_TASK", t.name)
        if not t.started and not bool(auto_start):
            return self._err("CANNOT_WRITE_WHEN_AUTO_START_FALSE_AND_TASK_NOT_RUNNING", t.name)
        if self.expired:
            return self._err("WRITE_FAILED_BECAUSE_WATCHDOG_EXPIRED", t.name)
        for i, ch in enumerate(t.chans):
            self._set_line(ch, bool(arr[i]))
        _out(written).value = int(n)
        return 0

    def _CreateWatchdogTimerTaskEx(self, dev: Any, name: Any, out: Any, timeout: float) -> int:
        d = dev.decode() if isinstance(dev, bytes) else str(dev)
        if d not in self.devices:
            return self._err("INVALID_DEVICE_ID", d)
        code = self._CreateTask(name, out)
        if code:
            return code
        t = self.tasks[_out(out).value]
        t.kind = "wdt"
        t.wdt_timeout_s = float(timeout)
        return 0

    def _CfgWatchdogDOExpirStates(self, h: Any, chans: Any, states: Any, n: int) -> int:
        t = self._task(h)
        if t is None or t.kind != "wdt":
            return self._err("INVALID_TASK", "watchdog states")
        names = [c.strip() for c in (chans.decode() if isinstance(chans, bytes) else str(chans)).split(",")]
        if len(names) != int(n):
            self.violations.append(f"watchdog states: {len(names)} channels, count {int(n)}")
        for ch, st in zip(names, np.asarray(states).tolist()):
            if not self._valid_chan("do", ch):
                return self._err("PHYSICAL_CHAN_DOES_NOT_EXIST", ch)
            t.wdt_states[ch] = int(st)
        return 0

    def _ControlWatchdogTask(self, h: Any, action: int) -> int:
        t = self._task(h)
        if t is None or t.kind != "wdt":
            return self._err("INVALID_TASK", "watchdog control")
        if int(action) == _WDT_RESET:
            t.wdt_last_reset = self.edge
        return 0

    def _GetExtendedErrorInfo(self, buf: Any, size: int) -> int:
        code, detail = self._last_error
        text = f"Stub DAQmx: {detail}.\n\nStatus Code: {code}".encode()[: max(int(size) - 1, 0)] + b"\0"
        ctypes.memmove(buf, text, len(text))
        return 0

    def _GetErrorString(self, code: int, buf: Any, size: int) -> int:
        text = f"Stub DAQmx warning {int(code)}".encode() + b"\0"
        ctypes.memmove(buf, text, min(int(size), len(text)))
        return 0


@contextmanager
def installed(lib: StubLib) -> Iterator[StubLib]:
    """Put ``lib`` under nidaqmx's library loader for the duration (restores the loader after)."""
    from nidaqmx._lib import DaqFunctionImporter, lib_importer

    saved = (lib_importer._windll, lib_importer._cdll, lib_importer._encoding)
    lib_importer._windll = DaqFunctionImporter(lib)
    lib_importer._cdll = DaqFunctionImporter(lib)
    lib_importer._encoding = "utf-8"
    try:
        yield lib
    finally:
        lib_importer._windll, lib_importer._cdll, lib_importer._encoding = saved

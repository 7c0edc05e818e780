"""A stub of the NI-DAQmx C library under the real ``nidaqmx`` Python layer, for hardware-less tests.

The real package (``Task``, ``Timing``, stream readers and writers, ``WatchdogTask`` and the
generated ``LibraryInterpreter``) runs unchanged; only the C functions it loads through
``nidaqmx._lib.lib_importer`` are replaced. Every C function here has its NIDAQmx.h
prototype and calling convention; a call is refused (``StubLib.violations`` and a
``ctypes.ArgumentError``, as ctypes would raise) when the caller did not declare
``argtypes`` matching it, passed the wrong number of arguments, an argument that does not
convert, or loaded it through the wrong loader (``windll`` for fixed-argument functions,
``cdll`` for the variadic attribute functions, as NIDAQmx.h declares them). Calling a
function that is not modelled raises ``DaqFunctionNotSupportedError`` from nidaqmx's own
importer, and an attribute id that is not modelled is a violation.

**Enums** are validated against :data:`NI_ENUMS`, copied from NI's code-generation metadata
(nidaqmx-python ``src/codegen/metadata/enums.py``, commit cbba5023): a value outside the
attribute's enum is refused with -200077 (``INVALID_ATTRIBUTE_VALUE``), as the driver does.

The device model is a PCIe-6321-like X-series board (or a USB-6361 without HWTSP), in
**virtual time** (:meth:`StubLib.clock_ns` is the host clock the backend is given):

* starting a task costs :attr:`StubLib.start_cost_s` (an AO started after the AI clock
  misses the edges that pass meanwhile: start order matters);
* the AI sample clock's edges are at ``k·period`` after the AI start; a wait returns
  :attr:`StubLib.return_latency_s` after the next edge, or at once (``isLate``) when the
  edge has passed; :meth:`StubLib.late` makes the loop busy past ``n`` edges;
* DAQmx's warm-up: the first ``NumOfWarmupIters`` waits (100 unless set) report no
  lateness; ``late_status`` chooses what a late wait returns under
  ConvertLateErrorsToWarnings (``"silent"``: status 0 and ``isLate`` only; ``"warning"``:
  209802) -- which one the real driver does is a bench question;
* HWTSP AO writes are latched at the next edge; writes outside the channel's min/max are
  refused (-200561); on-demand writes are output at once; a cleared task leaves the output
  where it was; :attr:`StubLib.ao` is what the amplifier sees;
* the watchdog expires when not reset for its timeout in virtual time and drives its DO
  lines to their expiration states; :meth:`StubLib.kill` ends the process either way the
  driver may handle it (tasks kept running, or cleared with the watchdog disarmed);
  :class:`Monostable` is the external heartbeat circuit.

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
    "DAQmxSetTimingAttribute": ("task", "i32", "..."),
    "DAQmxGetWatchdogAttribute": ("task", "str", "i32", "..."),
    "DAQmxGetPhysicalChanAttribute": ("str", "i32", "..."),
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
_DEV_ATTRS = {0x2FDC: "i32[]", 0x2FDD: "i32[]", 0x0631: "str", 0x29A9: "i32", 0x0632: "u32", 0x231E: "str",
              0x231F: "str", 0x2322: "str", 0x2990: "f64[]", 0x299B: "f64[]", 0x22CA: "bool32"}
_TASK_ATTRS = {0x1276: "str", 0x1273: "str", 0x2181: "u32"}
_CHAN_ATTRS = {0x187F: "i32"}
_TIMING_ATTRS = {0x1344: "f64", 0x2F1B: "str", 0x22C9: "f64", 0x1848: "f64"}
_TIMING_SET = {0x1848: "f64"}
_READ_ATTRS = {0x192A: "u64"}
_RT_ATTRS = {0x22EE: "bool32", 0x2319: "bool32", 0x22EF: "i32", 0x22ED: "u32"}
_WDT_ATTRS = {0x21A8: "bool32"}
_PHYS_ATTRS = {0x2342: "i32"}

#: enum values from NI's codegen metadata (nidaqmx-python src/codegen/metadata/enums.py, cbba5023),
#: written out here on purpose: the stub must not share the backend's constants
NI_ENUMS: dict[str, frozenset[int]] = {
    "WaitMode3": frozenset({12523, 12524}),                                  # WAIT_FOR_INTERRUPT, POLL
    "InputTermCfgWithDefault": frozenset({-1, 10083, 10078, 10106, 12529}),  # DEFAULT, RSE, NRSE, DIFF, PSEUDO_DIFF
    "AcquisitionType": frozenset({10178, 10123, 12522}),                     # FINITE, CONT, HW_TIMED_SINGLE_POINT
    "DigitalLineState": frozenset({10192, 10214, 10310, 10160}),             # HIGH, LOW, TRISTATE, NO_CHANGE
    "WatchdogControlAction": frozenset({0, 1}),                              # RESET_TIMER, CLEAR_EXPIRATION
    "TaskControlAction": frozenset({0, 1, 2, 3, 4, 5, 6}),
}
#: the attribute (or argument) each enum belongs to
_ENUM_OF_RT = {0x22EF: "WaitMode3"}
#: _TermCfg bitfield bits of each InputTermCfg value (what PHYSICAL_CHAN_AI_TERM_CFGS reports)
_TERM_BIT = {10083: 1, 10078: 2, 10106: 4, 12529: 8}

# DAQmx constants used by the model
HWTSP = 12522
TASK_COMMIT = 3
_CHAN_TYPE = {"ai": 10100, "ao": 10102, "di": 10151, "do": 10153}
_LEVEL_HIGH, _LEVEL_LOW = 10192, 10214
_WDT_RESET, _WDT_CLEAR = 0, 1
_DEFAULT_WARMUP = 100  # DAQmx's NumOfWarmupIters default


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
    n_lines: int = 24       # port0 (X-series: 32 on some, 8 on the 6321's port0 plus PFI ports 1, 2)
    serial: int = 0x1A2B3C4
    term_cfgs: int = 7      # _TermCfg bits: RSE | NRSE | DIFF (X-series: no pseudo-differential)
    ai_ranges: tuple[float, ...] = (-10.0, 10.0, -5.0, 5.0, -1.0, 1.0, -0.2, 0.2)
    ao_ranges: tuple[float, ...] = (-10.0, 10.0)
    conv_max_rate_hz: float = 250_000.0
    simulated: bool = False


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
    wdt_last_reset_ns: int = 0
    conv_rate: float = 0.0
    limits: tuple[float, float] = (-math.inf, math.inf)


class _CFunc:
    """One stub C function, as loaded through one loader: convention and prototype check, then the model."""

    def __init__(self, lib: StubLib, name: str, conv: str, impl: Callable[..., int]) -> None:
        self.lib = lib
        self.name = name
        self.conv = conv
        self.impl = impl
        self.argtypes: Any = None
        self.restype: Any = ctypes.c_int32

    def __call__(self, *args: Any) -> int:
        lib = self.lib
        proto = PROTOTYPES[self.name]
        fixed = [k for k in proto if k != "..."]
        want_conv = "cdll" if "..." in proto else "windll"
        problem = ""
        if self.conv != want_conv:
            problem = f"loaded through {self.conv}; NIDAQmx.h declares it for {want_conv}"
        elif self.argtypes is None:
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


class _Loader:
    """What ``lib_importer.windll`` / ``.cdll`` load from: the stub's functions under one convention."""

    def __init__(self, lib: StubLib, conv: str) -> None:
        self._lib = lib
        self._conv = conv

    def __getattr__(self, name: str) -> _CFunc:
        if not name.startswith("DAQmx") or name not in PROTOTYPES:
            raise AttributeError(name)
        fn = self._lib._func(self._conv, name)
        setattr(self, name, fn)  # later look-ups are plain attributes, as on a ctypes CDLL
        return fn


def _out(arg: Any) -> Any:
    """The ctypes object an output argument (byref or pointer) refers to."""
    obj = getattr(arg, "_obj", None)
    return obj if obj is not None else arg.contents


def _hval(h: Any) -> int:
    return int(h.value if isinstance(h, ctypes.c_void_p) else h or 0)


def _text(b: Any) -> str:
    return b.decode() if isinstance(b, bytes) else str(b or "")


def _port(line: str) -> str:
    return line.rsplit("/", 1)[0]


@dataclass
class Monostable:
    """The external heartbeat circuit: a retriggerable monostable on ``line`` (docs/realtime.md).

    Triggered by rising edges (a 74HC123's B input); its output (amplifier allowed) is high
    while the line rose within the last ``timeout_s``. ANDed with the enable line it is the
    amplifier's enable input.
    """

    lib: StubLib
    line: str
    timeout_s: float

    def output(self) -> bool:
        last = self.lib.line_rose_ns.get(self.line)
        return last is not None and self.lib.t_ns - last <= self.timeout_s * 1e9


class StubLib:
    """The stub library (see the module doc); ``installed`` puts it under nidaqmx's loader.

    Parameters
    ----------
    devices
        Devices present (default: one PCIe-6321 ``Dev1``).
    ai
        ``ai(physical_channel, edge, ao_outputs) -> volts`` for each AI read.
    late_status
        What a late wait returns under ConvertLateErrorsToWarnings: ``"silent"`` (status 0,
        ``isLate`` set) or ``"warning"`` (209802 and ``isLate``).
    """

    start_cost_s = 150e-6      #: virtual time a DAQmxStartTask takes, s
    return_latency_s = 20e-6   #: an on-time wait returns this long after its edge, s

    def __init__(self, devices: list[StubDevice] | None = None,
                 ai: Callable[[str, int, dict[str, float]], float] | None = None,
                 late_status: str = "silent") -> None:
        self.devices = {d.name: d for d in (devices if devices is not None else [StubDevice()])}
        self.ai_fn = ai or (lambda ch, edge, ao: 0.0)
        self.late_status = late_status
        self.calls: list[str] = []
        self.violations: list[str] = []
        self.tasks: dict[int, _Task] = {}
        self.ao: dict[str, float] = {}
        self.ao_log: list[tuple[int, str, float]] = []
        self.lines: dict[str, bool] = {}
        self.line_log: list[tuple[int, str, bool]] = []
        self.line_rose_ns: dict[str, int] = {}
        self.di: dict[str, bool] = {}
        self.t_ns = 1_000_000_000  # virtual host time
        self.edge = 0          # AI sample clock edges since the AI task started
        self.served = 0        # the edge the last wait returned on
        self.waits = 0         # waits since the AI task started
        self.period_s = 0.0
        self.clock0_ns = 0
        self.clock_running = False
        self.expired = False
        self.killed = False
        self.warmup = _DEFAULT_WARMUP
        self._late: dict[int, tuple[int, float]] = {}
        self._inject: dict[str, Any] = {}
        self._next = 0x1000
        self._last_error: tuple[int, str] = (0, "")
        self._funcs: dict[tuple[str, str], _CFunc] = {}
        self.windll = _Loader(self, "windll")
        self.cdll = _Loader(self, "cdll")

    # ------------------------------------------------------------------ test controls
    def clock_ns(self) -> int:
        """The host's monotonic clock in the model, ns (give it to the backend)."""
        return self.t_ns

    def late(self, wait_index: int, missed: int, late_by_s: float = 25e-6) -> None:
        """The ``wait_index``-th wait (1-based, since the AI start) is called ``late_by_s`` after
        the edge ``missed + 1`` edges past the one the previous wait returned on: ``missed``
        edges go unserved."""
        self._late[wait_index] = (missed, late_by_s)

    def fail_next(self, function: str, code_or_exc: int | BaseException) -> None:
        """The next call of ``function`` returns ``code`` (or raises the exception)."""
        self._inject[function] = code_or_exc

    def advance(self, seconds: float) -> None:
        """Let virtual time pass with nobody calling (a hung or killed process)."""
        self._advance_to(self.t_ns + round(seconds * 1e9))

    def kill(self, *, driver_cleans_up: bool) -> None:
        """The process dies (``kill -9``): nobody calls again.

        ``driver_cleans_up``: the driver clears the dead process's tasks -- the watchdog goes
        with them, AO and DO lines keep their last values. Else every task keeps running
        (the AI clock, the watchdog ageing).
        """
        self.killed = True
        if driver_cleans_up:
            for h in list(self.tasks):
                self._ClearTask(h)

    def task_names(self) -> list[str]:
        """Names of the tasks still open (not cleared)."""
        return [t.name for t in self.tasks.values()]

    # ------------------------------------------------------------------ loader protocol
    def _func(self, conv: str, name: str) -> _CFunc:
        fn = self._funcs.get((conv, name))
        if fn is None:
            fn = _CFunc(self, name, conv, getattr(self, "_" + name[5:]))
            self._funcs[(conv, name)] = fn
        return fn

    # ------------------------------------------------------------------ time
    def _edge_ns(self, k: int) -> int:
        return self.clock0_ns + round(k * self.period_s * 1e9)

    def _advance_to(self, t_ns: int) -> None:
        """Move virtual time to ``t_ns``: the AI clock's edges in between, the watchdog ageing."""
        while self.clock_running and self._edge_ns(self.edge + 1) <= t_ns:
            self.t_ns = self._edge_ns(self.edge + 1)
            self._tick_edge()
            self._age_watchdogs()
        self.t_ns = max(self.t_ns, t_ns)
        self._age_watchdogs()

    def _age_watchdogs(self) -> None:
        for t in self.tasks.values():
            if t.kind == "wdt" and t.started and not self.expired:
                t_exp = t.wdt_last_reset_ns + round(t.wdt_timeout_s * 1e9)
                if self.t_ns > t_exp:
                    self.expired = True
                    for ch, st in t.wdt_states.items():
                        self._set_line(ch, st == _LEVEL_HIGH, at_ns=t_exp)

    # ------------------------------------------------------------------ model helpers
    def _err(self, name: str, detail: str) -> int:
        code = _code(name)
        self._last_error = (code, detail)
        return code

    def _bad_enum(self, enum: str, value: int, what: str) -> int:
        self.violations.append(f"{what}: {value} is not in NI's enum {enum}")
        return self._err("INVALID_ATTRIBUTE_VALUE", f"{what}: {value} is not a valid {enum} value")

    def _task(self, h: Any) -> _Task | None:
        return self.tasks.get(_hval(h))

    def _set_ao(self, ch: str, v: float) -> None:
        if self.ao.get(ch) != v:
            self.ao[ch] = v
            self.ao_log.append((self.edge, ch, v))

    def _set_line(self, ch: str, v: bool, at_ns: int | None = None) -> None:
        if self.lines.get(ch) != v:
            self.lines[ch] = v
            self.line_log.append((self.edge, ch, v))
            if v:
                self.line_rose_ns[ch] = self.t_ns if at_ns is None else at_ns

    def _tick_edge(self) -> None:
        """One AI sample clock edge: started HWTSP AO tasks latch their pending value."""
        self.edge += 1
        for t in self.tasks.values():
            if t.kind == "ao" and t.timed and t.started and t.pending is not None:
                for ch in t.chans:
                    self._set_ao(ch, t.pending)
                t.pending = None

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
        if len(parts) != 2 or not parts[1].startswith("line") or not parts[1][4:].isdigit():
            return False
        n_lines = {"port0": dev.n_lines, "port1": 8, "port2": 8}.get(parts[0], 0)
        return int(parts[1][4:]) < n_lines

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
        if kind in ("i32[]", "f64[]"):
            ptr, size = args[0], int(args[1])
            vals = list(value)
            if size == 0:
                return len(vals)
            ctype = ctypes.c_int32 if kind == "i32[]" else ctypes.c_double
            arr = (ctype * size).from_address(int(ptr.value))
            for i, v in enumerate(vals[:size]):
                arr[i] = v
            return 0
        _out(args[0]).value = value
        return 0

    def _getter(self, table: dict[int, str], attr: int, value_fn: Callable[[], Any], what: str,
                args: tuple[Any, ...]) -> int:
        kind = table.get(int(attr))
        if kind is None:
            self.violations.append(f"{what}: attribute 0x{int(attr):X} is not modelled")
            return self._err("ATTR_NOT_SUPPORTED", f"{what} 0x{int(attr):X}")
        expected = {"str": 2, "i32[]": 2, "f64[]": 2}.get(kind, 1)
        if len(args) != expected:
            self.violations.append(f"{what} 0x{int(attr):X}: {len(args)} variadic arguments for {kind}")
            return self._err("ATTR_NOT_SUPPORTED", what)
        if expected == 1:
            target = _out(args[0])
            if type(target) is not _kinds()[kind]:
                self.violations.append(f"{what} 0x{int(attr):X}: {type(target).__name__} for {kind}")
                return self._err("ATTR_NOT_SUPPORTED", what)
        return self._put(kind, value_fn(), args)

    # ------------------------------------------------------------------ C functions: system and device
    def _SetRuntimeEnvironment(self, *_a: Any) -> int:
        return 0

    def _GetSystemInfoAttribute(self, attr: int, *args: Any) -> int:
        vals = {0x1272: 23, 0x1923: 5, 0x2F22: 0, 0x193B: ", ".join(self.devices)}
        return self._getter(_SYS_ATTRS, attr, lambda: vals[int(attr)], "system", args)

    def _GetDeviceAttribute(self, dev_name: Any, attr: int, *args: Any) -> int:
        dev = self.devices.get(_text(dev_name))
        if dev is None:
            return self._err("INVALID_DEVICE_ID", f"device {dev_name!r}")
        modes = [10178, 10123] + ([HWTSP] if dev.hwtsp else [])  # finite, continuous (+ HWTSP)
        d = dev.name
        vals = {0x2FDC: modes, 0x2FDD: modes, 0x0631: dev.product_type, 0x29A9: dev.category,
                0x0632: dev.serial, 0x231E: ", ".join(f"{d}/ai{i}" for i in range(dev.n_ai)),
                0x231F: ", ".join(f"{d}/ao{i}" for i in range(dev.n_ao)),
                0x2322: ", ".join([f"{d}/port0/line{i}" for i in range(dev.n_lines)]
                                  + [f"{d}/port{p}/line{i}" for p in (1, 2) for i in range(8)]),
                0x2990: dev.ai_ranges, 0x299B: dev.ao_ranges, 0x22CA: dev.simulated}
        return self._getter(_DEV_ATTRS, attr, lambda: vals[int(attr)], "device", args)

    def _GetPhysicalChanAttribute(self, phys: Any, attr: int, *args: Any) -> int:
        ch = _text(phys)
        dev = self._device_of(ch)
        if dev is None or not self._valid_chan("ai", ch):
            return self._err("PHYSICAL_CHAN_DOES_NOT_EXIST", ch)
        return self._getter(_PHYS_ATTRS, attr, lambda: dev.term_cfgs, "physical channel", args)

    # ------------------------------------------------------------------ C functions: task attributes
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
        conv_max = dev.conv_max_rate_hz if dev else 0.0
        vals = {0x1344: t.rate, 0x2F1B: f"/{dev.name if dev else '?'}/{t.kind}/SampleClock", 0x22C9: conv_max,
                0x1848: t.conv_rate or min(conv_max, 1.0 / (1.0 / conv_max + 10e-6)) if conv_max else 0.0}
        return self._getter(_TIMING_ATTRS, attr, lambda: vals[int(attr)], "timing", args)

    def _SetTimingAttribute(self, h: Any, attr: int, *args: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "timing attribute")
        kind = _TIMING_SET.get(int(attr))
        if kind is None or len(args) != 1 or type(args[0]) is not _kinds()[kind]:
            self.violations.append(f"timing set 0x{int(attr):X}: {args!r} is not one {kind}")
            return self._err("ATTR_NOT_SUPPORTED", "timing attribute")
        dev = self._device_of(t.chans[0]) if t.chans else None
        value = float(args[0].value)
        if dev is not None and not 0.0 < value <= dev.conv_max_rate_hz:
            return self._err("INVALID_ATTRIBUTE_VALUE", f"convert rate {value}")
        t.conv_rate = value
        return 0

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
        value = int(args[0].value)
        enum = _ENUM_OF_RT.get(int(attr))
        if enum is not None and value not in NI_ENUMS[enum]:
            return self._bad_enum(enum, value, f"real-time 0x{int(attr):X}")
        t.rt[int(attr)] = value
        return 0

    # ------------------------------------------------------------------ C functions: tasks and channels
    def _CreateTask(self, name: Any, out: Any) -> int:
        h = self._next
        self._next += 0x10
        text = _text(name)
        if any(t.name == text for t in self.tasks.values()):
            return self._err("DUPLICATE_TASK", text)
        self.tasks[h] = _Task(h, text or f"_unnamedTask<{h:X}>")
        _out(out).value = h
        return 0

    def _add_chan(self, h: Any, kind: str, phys: Any, *config: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", f"create {kind} channel")
        ch = _text(phys)
        if not self._valid_chan(kind, ch):
            return self._err("PHYSICAL_CHAN_DOES_NOT_EXIST", ch)
        t.kind = kind
        t.chans.append(ch)
        t.config.append(config)
        return 0

    def _CreateAIVoltageChan(self, h: Any, phys: Any, _n: Any, term: int, lo: float, hi: float, _u: int,
                             _s: Any) -> int:
        term = int(term)
        if term not in NI_ENUMS["InputTermCfgWithDefault"]:
            return self._bad_enum("InputTermCfgWithDefault", term, "AI terminal configuration")
        dev = self._device_of(_text(phys))
        if dev is not None and term != -1 and not dev.term_cfgs & _TERM_BIT[term]:
            return self._err("INVALID_ATTRIBUTE_VALUE", f"{dev.product_type} AI does not support terminal {term}")
        if dev is not None and max(abs(float(lo)), abs(float(hi))) > max(abs(v) for v in dev.ai_ranges):
            return self._err("INVALID_ATTRIBUTE_VALUE", f"AI range [{lo}, {hi}] V")
        return self._add_chan(h, "ai", phys, term, float(lo), float(hi))

    def _CreateAOVoltageChan(self, h: Any, phys: Any, _n: Any, lo: float, hi: float, _u: int, _s: Any) -> int:
        dev = self._device_of(_text(phys))
        if float(lo) >= float(hi) or (dev is not None and max(abs(float(lo)), abs(float(hi)))
                                      > max(abs(v) for v in dev.ao_ranges)):
            return self._err("INVALID_ATTRIBUTE_VALUE", f"AO range [{lo}, {hi}] V")
        code = self._add_chan(h, "ao", phys, float(lo), float(hi))
        t = self._task(h)
        if not code and t is not None:
            t.limits = (float(lo), float(hi))
        return code

    def _CreateDIChan(self, h: Any, lines: Any, _n: Any, _g: int) -> int:
        return self._add_chan(h, "di", lines)

    def _CreateDOChan(self, h: Any, lines: Any, _n: Any, _g: int) -> int:
        return self._add_chan(h, "do", lines)

    def _CfgSampClkTiming(self, h: Any, source: Any, rate: float, _edge: int, mode: int, _n: int) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "timing")
        if int(mode) not in NI_ENUMS["AcquisitionType"]:
            return self._bad_enum("AcquisitionType", int(mode), "sample mode")
        t.timed = True
        t.rate = 1e8 / round(1e8 / float(rate))  # 100 MHz timebase divider
        t.source = _text(source)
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
        if int(action) not in NI_ENUMS["TaskControlAction"]:
            return self._bad_enum("TaskControlAction", int(action), "task control")
        return self._commit(t) if int(action) == TASK_COMMIT else 0

    def _StartTask(self, h: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "start")
        self._advance_to(self.t_ns + round(self.start_cost_s * 1e9))  # a start takes time: edges may pass
        if t.kind == "wdt":
            t.started = True
            t.wdt_last_reset_ns = self.t_ns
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
            self.clock0_ns = self.t_ns
            self.edge = self.served = self.waits = 0
            self.warmup = t.rt.get(0x22ED, _DEFAULT_WARMUP)
        return 0

    def _latch_if_a_clock_passed(self, t: _Task) -> None:
        """A stop or clear of an HWTSP AO task: if the AI clock ran for a period in real time since
        the write, an edge latched it (the stub's edges otherwise advance only with virtual time)."""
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

    # ------------------------------------------------------------------ C functions: per cycle
    def _WaitForNextSampleClock(self, h: Any, timeout: float, is_late: Any) -> int:
        t = self._task(h)
        _out(is_late).value = False
        if t is None:
            return self._err("INVALID_TASK", "wait")
        if not (t.kind == "ai" and t.timed and t.mode == HWTSP):
            return self._err("CANNOT_PERFORM_OP_WHEN_TASK_NOT_RUNNING", "wait: not an HWTSP AI task")
        if not t.started:
            return self._err("CANNOT_PERFORM_OP_WHEN_TASK_NOT_RUNNING", "wait: task not started")
        self.waits += 1
        busy = self._late.pop(self.waits, None)
        if busy is not None:  # the loop was busy past `missed + 1` edges: it calls just after the last
            missed, late_by_s = busy
            self._advance_to(self._edge_ns(self.served + missed + 1) + round(late_by_s * 1e9))
        passed = self.edge - self.served
        if passed < 1:  # on time: block until the next edge, return a little after it
            self._advance_to(self._edge_ns(self.edge + 1) + round(self.return_latency_s * 1e9))
            self.served = self.edge
            return 0
        self.served = self.edge  # late: return at once, on the latest edge
        if self.waits <= self.warmup:  # DAQmx's warm-up: no lateness reported
            return 0
        _out(is_late).value = True
        if t.rt.get(0x22EE):
            return 0 if self.late_status == "silent" else _code("W:WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK")
        name = ("WAIT_FOR_NEXT_SAMP_CLK_DETECTED_3_OR_MORE_SAMP_CLKS" if passed >= 3
                else "WAIT_FOR_NEXT_SAMP_CLK_DETECTED_MISSED_SAMP_CLK")
        return self._err(name, f"{passed - 1} sample clocks missed")

    def _ReadAnalogF64(self, h: Any, n: int, timeout: float, fill: int, arr: Any, size: int, read: Any,
                       _r: Any) -> int:
        t = self._task(h)
        if t is None:
            return self._err("INVALID_TASK", "read")
        if t.kind != "ai":
            return self._err("READ_NO_INPUT_CHANS_IN_TASK", t.name)
        if int(n) * len(t.chans) > int(size):
            return self._err("READ_BUFFER_TOO_SMALL", t.name)
        if not t.started and t.timed:  # an on-demand task starts implicitly; an HWTSP one must run
            return self._err("CANNOT_READ_WHEN_AUTO_START_FALSE_HW_TIMED_SINGLE_PT_AND_TASK_NOT_RUNNING", t.name)
        per = int(n) if int(n) > 0 else 1
        for i, ch in enumerate(t.chans):  # grouped by channel: n samples of each
            v = self.ai_fn(ch, self.edge, dict(self.ao))
            for j in range(per):
                arr[i * per + j] = v
        _out(read).value = per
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
        lo, hi = t.limits
        if not lo <= v <= hi:
            return self._err("INVALID_AO_DATA_WRITE", f"{v} V outside the channel's [{lo}, {hi}] V")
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

    # ------------------------------------------------------------------ C functions: watchdog
    def _CreateWatchdogTimerTaskEx(self, dev: Any, name: Any, out: Any, timeout: float) -> int:
        d = _text(dev)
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
        from nidaqmx.utils import unflatten_channel_string

        names = unflatten_channel_string(_text(chans))  # nidaqmx flattens "Dev1/port1/line0:1"
        if len(names) != int(n):
            self.violations.append(f"watchdog states: {len(names)} channels, count {int(n)}")
        for ch, st in zip(names, np.asarray(states).tolist()):
            if int(st) not in NI_ENUMS["DigitalLineState"]:
                return self._bad_enum("DigitalLineState", int(st), f"watchdog expiration state of {ch}")
            if not self._valid_chan("do", ch):
                return self._err("PHYSICAL_CHAN_DOES_NOT_EXIST", ch)
            t.wdt_states[ch] = int(st)
        return 0

    def _ControlWatchdogTask(self, h: Any, action: int) -> int:
        t = self._task(h)
        if t is None or t.kind != "wdt":
            return self._err("INVALID_TASK", "watchdog control")
        if int(action) not in NI_ENUMS["WatchdogControlAction"]:
            return self._bad_enum("WatchdogControlAction", int(action), "watchdog control")
        if int(action) == _WDT_RESET:
            t.wdt_last_reset_ns = self.t_ns  # on an expired watchdog: accepted, changes nothing
        else:
            self.expired = False  # lines stay at their expiration states until written
        return 0

    def _GetWatchdogAttribute(self, h: Any, lines: Any, attr: int, *args: Any) -> int:
        t = self._task(h)
        if t is None or t.kind != "wdt":
            return self._err("INVALID_TASK", "watchdog attribute")
        if int(attr) == 0x21A8 and not t.started:
            return self._err("CANNOT_PERFORM_OP_WHEN_TASK_NOT_RUNNING", "watchdog expired: task not running")
        self._age_watchdogs()
        return self._getter(_WDT_ATTRS, attr, lambda: self.expired, "watchdog", args)

    # ------------------------------------------------------------------ C functions: errors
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
    lib_importer._windll = DaqFunctionImporter(lib.windll)
    lib_importer._cdll = DaqFunctionImporter(lib.cdll)
    lib_importer._encoding = "utf-8"
    try:
        yield lib
    finally:
        lib_importer._windll, lib_importer._cdll, lib_importer._encoding = saved

"""NI-DAQmx backend: two analog inputs (force, position), one analog output, hardware-timed single point.

Uses the official ``nidaqmx`` package (extra ``nidaq``; versions :data:`SUPPORTED_NIDAQMX`),
imported when the rig is opened, never at module import. Supported devices: PCIe/PXIe
X-series (63xx), which run hardware-timed single point (HWTSP) on AI and AO. USB X-series
and CompactDAQ cannot do HWTSP AO and are refused at open with the DAQmx status code.

The 10 kHz cycle, as an NI application engineer would set it up:

* **open** (raises :class:`~puncture_rt.core.errors.HardwareError`): check the nidaqmx version,
  the device and its HWTSP support; create the AI task (force, position), set the
  real-time properties (late errors become warnings, missed samples reported, wait
  mode), read back the rate DAQmx accepted; create the AO task clocked by the AI task's
  own sample-clock terminal (read from the AI task, not built from the device name);
  commit both; write the safe voltage to the AO before anything starts; start the
  alarm-line DI task; arm the optional fail-safe line and its watchdog task.
* **activate** (the lifecycle hook the run driver calls just before the first tick; the
  first :meth:`NidaqBackend.wait_sample` does it when nobody did): start AO, then AI (the
  AO waits for the AI clock), the watchdog, and enable the amplifier. So the clock starts
  just before the first tick, not seconds earlier while the recorder starts.
* **each tick**: ``DAQmxWaitForNextSampleClock`` (not wrapped by nidaqmx-python; called
  through nidaqmx's own library loader, :class:`~puncture_rt.hal._nidaq_c.ClockWait`); a late wait is a counted
  warning and the clocks it missed are counted from ``TotalSampPerChanAcquired`` into
  :attr:`NidaqBackend.missed_clocks`, which the fixed-rate clock turns into missed
  periods (the deadline watchdog sees them). Then one AI read
  (``AnalogMultiChannelReader``, shape checks off), the alarm line
  (``DigitalSingleChannelReader`` on a started task, preallocated buffer) and one AO
  write (``AnalogSingleChannelWriter``, no auto-start).
* **deactivate** (after the rig wrote the safe output): wait one period so the AI clock
  latches it, drive the fail-safe line to "inhibit", stop AO, then AI and the watchdog.
* **close** (also after an exception; safe twice): the same if still running (writing the
  safe voltage first), then close AO, then AI, DI, DO and the watchdog, then an on-demand
  safe write in a new task as a backstop.

``read``/``write``/``wait_sample`` never raise (any exception, also after ``close``, is
an ERROR status; the last one is kept in :attr:`NidaqBackend.last_error`).

Channel names in the rig file are short (``ai0``) and joined with ``channels.device``
(``Dev1/ai0``); a name that already contains a device (``Dev2/ai3``) is used as written.

**Status: tested against the real nidaqmx Python layer with its C library replaced by a
signature-checking stub (tests/nidaq_stub.py). It has not been run on NI hardware.**
"""

from __future__ import annotations

import ctypes
import importlib
import importlib.metadata
import math
import time
import warnings
from typing import Any

from puncture_rt.config.rig import RigConfig, TerminalConfig
from puncture_rt.core.errors import DaqError, DaqNotFoundError, HardwareError
from puncture_rt.hal import _nidaq_c as C
from puncture_rt.hal.base import AnalogIn, DaqBackend, Status
from puncture_rt.hal.drivers import AmplifierDriver

_BACKEND = "nidaq"
_LOCAL_PREFIXES = ("ai", "ao", "port", "ctr", "pfi")

#: nidaqmx-python versions this backend was checked against (it uses ``Task._handle``,
#: ``Task._interpreter`` and ``nidaqmx._lib.lib_importer``, which are private).
SUPPORTED_NIDAQMX = ((1, 0), (1, 8))

#: late warnings the read/write calls return under ConvLateErrorsToWarnings; counted by the wait,
#: so nidaqmx's warnings.warn must not print them from the loop thread
_LATE_WARNING_RE = r"\s*Warning (209800|209801|209802) occurred"


def channel_path(device: str, name: str) -> str:
    """Physical channel for ``name`` on ``device``: ``("Dev1", "ai0") -> "Dev1/ai0"``.

    Digital lines get the device too (``"port0/line0" -> "Dev1/port0/line0"``). A name whose
    first part is a device (``"Dev2/ai3"``, ``"PXI1Slot2/ai0"``) is returned as is.
    """
    name = name.strip().lstrip("/")
    if not name:
        raise HardwareError(backend=_BACKEND, reason="empty channel name")
    first = name.split("/", 1)[0].lower()
    if "/" in name and not first.startswith(_LOCAL_PREFIXES):
        return name
    return f"{device}/{name}"


def channel_map(rig: RigConfig) -> dict[str, str | None]:
    """The rig's channels as NI-DAQmx physical channels (``force``, ``position``, ``command``,
    ``position_alarm``, ``failsafe``)."""
    ch = rig.channels
    fs = rig.nidaq.failsafe
    return {
        "force": channel_path(ch.device, ch.force_ai),
        "position": channel_path(ch.device, ch.position_ai),
        "command": channel_path(ch.device, ch.command_ao),
        "position_alarm": channel_path(ch.device, ch.position_invalid_di) if ch.position_invalid_di else None,
        "failsafe": channel_path(ch.device, fs.line) if fs is not None else None,
    }


def _one_line(exc: BaseException) -> str:
    for line in str(exc).strip().splitlines():
        if line.strip() and not line.strip().startswith("Status Code"):
            return line.strip()
    return type(exc).__name__


def _as_daq_error(exc: BaseException, context: str = "") -> HardwareError:
    """Any failure during setup as one line, keeping the DAQmx status code."""
    if isinstance(exc, HardwareError):
        return exc
    code = getattr(exc, "error_code", None)
    prefix = f"{context}: " if context else ""
    if isinstance(exc, importlib.import_module("nidaqmx.errors").DaqNotFoundError):
        return DaqNotFoundError(backend=_BACKEND, reason="the NI-DAQmx driver is not installed (nidaqmx found "
                                                         "no NI-DAQmx C library; python -m nidaqmx installdriver)")
    return DaqError(backend=_BACKEND, reason=prefix + _one_line(exc), code=int(code) if code is not None else None)


def _import_nidaqmx() -> Any:
    try:
        nidaqmx = importlib.import_module("nidaqmx")
    except ImportError:
        raise HardwareError(backend=_BACKEND, reason="the 'nidaqmx' package is not installed "
                                                     "(pip install 'puncture-rt[nidaq]', and the NI-DAQmx driver)") from None
    try:
        version = importlib.metadata.version("nidaqmx")
    except importlib.metadata.PackageNotFoundError:
        version = str(getattr(nidaqmx, "__version__", "0"))
    parts = tuple(int(p) for p in (version.split(".") + ["0"])[:2] if p.isdigit())
    lo, hi = SUPPORTED_NIDAQMX
    if len(parts) != 2 or not lo <= parts < hi:
        raise HardwareError(backend=_BACKEND, reason=f"nidaqmx {version} is not supported "
                                                     f"(need >={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]})")
    return nidaqmx


#: our TerminalConfig → the nidaqmx.constants.TerminalConfiguration member name
_NI_TERMINAL: dict[TerminalConfig, str] = {
    TerminalConfig.DEFAULT: "DEFAULT", TerminalConfig.RSE: "RSE", TerminalConfig.NRSE: "NRSE",
    TerminalConfig.DIFFERENTIAL: "DIFF", TerminalConfig.PSEUDO_DIFFERENTIAL: "PSEUDO_DIFF",
}


class NidaqBackend(DaqBackend):
    """NI-DAQmx DAQ in volts, paced by the AI sample clock.

    Parameters
    ----------
    rig
        Rig description (channels, ranges, ``[nidaq]`` options).
    period_ns
        Control period, ns (the sample clock rate is 1e9/period_ns).
    timeout_s
        Timeout of each wait/read/write, s (default: ``rig.nidaq.timeout_s``).

    Attributes
    ----------
    safe_V
        DAQ output for the amplifier's safe output (piezo 0 V clamped into the commandable
        interval), V: written before start, on close and by the backstop.
    accepted_rate_hz
        Sample-clock rate DAQmx accepted (read back at open), Hz.
    late_cycles
        Waits that DAQmx reported late.
    missed_clocks
        Clocks missed before the edge the last wait returned on.
    missed_clocks_total
        Sum of :attr:`missed_clocks` over the run.
    errors
        Per-cycle calls that returned ERROR.
    last_error
        The exception behind the last ERROR (kept, not formatted, in the loop).
    """

    hardware_paced = True

    def __init__(self, rig: RigConfig, *, period_ns: int = 100_000, timeout_s: float | None = None) -> None:
        if period_ns <= 0:
            raise HardwareError(backend=_BACKEND, reason=f"period_ns must be positive (got {period_ns})")
        self.rig = rig
        self.period_ns = int(period_ns)
        self.rate_hz = 1e9 / self.period_ns
        self.timeout_s = float(timeout_s if timeout_s is not None else rig.nidaq.timeout_s)
        self.channels = channel_map(rig)
        amp = AmplifierDriver(rig.amplifier, rig.channels.ao_range_V)
        self.safe_V = amp.to_daq_V(amp.clamp(math.nan))
        self.accepted_rate_hz = math.nan
        self.late_cycles = 0
        self.missed_clocks = 0
        self.missed_clocks_total = 0
        self.errors = 0
        self.last_error: BaseException | None = None
        self._nidaqmx: Any = None
        self._ai: Any = None
        self._ao: Any = None
        self._di: Any = None
        self._do: Any = None
        self._wdt: Any = None
        self._reader: Any = None
        self._writer: Any = None
        self._di_reader: Any = None
        self._do_writer: Any = None
        self._wait: C.ClockWait | None = None
        self._buf: Any = None
        self._alarm: Any = None
        self._clocks = 0
        self._started = False
        self._ever_started = False
        self._open = False
        self._wdt_every = 1
        self._wdt_count = 0
        self._enable = True

    # ------------------------------------------------------------------ setup
    def open(self) -> None:
        """Check driver and device, create, configure and commit the tasks; write the safe output.

        The tasks start on the first :meth:`wait_sample`. Raises HardwareError (DaqError with
        the DAQmx status code when a DAQmx call failed).
        """
        nidaqmx = _import_nidaqmx()
        self._nidaqmx = nidaqmx
        warnings.filterwarnings("ignore", message=_LATE_WARNING_RE,
                                category=importlib.import_module("nidaqmx.errors").DaqWarning)
        try:
            unsupported = self._check_device(nidaqmx)
            try:
                self._create_tasks(nidaqmx)
            except Exception as exc:  # noqa: BLE001 - DAQmx refusing HWTSP: keep its code, add why
                raise _as_daq_error(exc, unsupported) from None
            self._open = True
        except BaseException as exc:
            self.close()
            if isinstance(exc, Exception):
                raise _as_daq_error(exc) from None
            raise

    def _check_device(self, nidaqmx: Any) -> str:
        """Device present; returns why it cannot do HWTSP ("" when its sample modes include it)."""
        device = self.rig.channels.device
        names = list(nidaqmx.system.System.local().devices.device_names)
        if device not in names:
            raise DaqError(backend=_BACKEND, reason=f"device {device!r} not found (devices: {', '.join(names) or 'none'})")
        dev = nidaqmx.system.Device(device)
        try:
            ai_modes = {m.value for m in dev.ai_samp_modes}
            ao_modes = {m.value for m in dev.ao_samp_modes}
        except Exception:  # noqa: BLE001 - an older driver without these properties: the commit decides
            return ""
        missing = [k for k, modes in (("AI", ai_modes), ("AO", ao_modes)) if C.HWTSP not in modes]
        if not missing:
            return ""
        return (f"device {device!r} ({dev.product_type}) has no hardware-timed single point on "
                f"{'/'.join(missing)}; use a PCIe/PXIe X-series board")

    def _create_tasks(self, nidaqmx: Any) -> None:
        import numpy as np

        const = importlib.import_module("nidaqmx.constants")
        readers = importlib.import_module("nidaqmx.stream_readers")
        writers = importlib.import_module("nidaqmx.stream_writers")
        ch = self.rig.channels
        opts = self.rig.nidaq
        single = const.AcquisitionType.HW_TIMED_SINGLE_POINT
        ai = nidaqmx.Task("puncture-rt-ai")
        self._ai = ai
        terminal = getattr(const.TerminalConfiguration, _NI_TERMINAL[ch.ai_terminal])
        for key in ("force", "position"):
            ai.ai_channels.add_ai_voltage_chan(self.channels[key], terminal_config=terminal,
                                               min_val=-ch.ai_range_V, max_val=ch.ai_range_V)
        ai.timing.cfg_samp_clk_timing(self.rate_hz, sample_mode=single)
        true = importlib.import_module("nidaqmx._lib").c_bool32(True)  # bool32, as nidaqmx's own bool setters pass
        C.set_real_time(ai, C.RT_CONV_LATE_ERRORS_TO_WARNINGS, true)
        C.set_real_time(ai, C.RT_REPORT_MISSED_SAMP, true)
        C.set_real_time(ai, C.RT_WAIT_FOR_NEXT_SAMP_CLK_WAIT_MODE, ctypes.c_int32(C.WAIT_MODE_VALUE[opts.wait_mode]))
        ai.control(const.TaskMode.TASK_COMMIT)
        accepted = float(ai.timing.samp_clk_rate)
        self.accepted_rate_hz = accepted
        if abs(accepted - self.rate_hz) > 1e-6 * self.rate_hz:
            raise DaqError(backend=_BACKEND, reason=f"DAQmx accepted a {accepted:.6g} Hz sample clock for the "
                                                    f"{self.rate_hz:.6g} Hz loop; choose a rate the timebase divides")
        clock_term = str(ai.timing.samp_clk_term)
        ao = nidaqmx.Task("puncture-rt-ao")
        self._ao = ao
        ao.ao_channels.add_ao_voltage_chan(self.channels["command"], min_val=-ch.ao_range_V, max_val=ch.ao_range_V)
        ao.timing.cfg_samp_clk_timing(accepted, source=clock_term, sample_mode=single)
        C.set_real_time(ao, C.RT_CONV_LATE_ERRORS_TO_WARNINGS, true)
        ao.control(const.TaskMode.TASK_COMMIT)
        self._writer = writers.AnalogSingleChannelWriter(ao.out_stream, auto_start=False)
        self._writer.write_one_sample(self.safe_V, timeout=self.timeout_s)  # latched by the first AI clock
        self._reader = readers.AnalogMultiChannelReader(ai.in_stream)
        self._reader.verify_array_shape = False
        self._buf = np.zeros(2, dtype=np.float64)
        if self.channels["position_alarm"]:
            di = nidaqmx.Task("puncture-rt-di")
            self._di = di
            di.di_channels.add_di_chan(self.channels["position_alarm"])
            di.start()  # on demand; a started task reads without an implicit start/stop per call
            self._di_reader = readers.DigitalSingleChannelReader(di.in_stream)
            self._di_reader.verify_array_shape = False
            self._alarm = np.zeros(1, dtype=bool)
        fs = opts.failsafe
        if fs is not None:
            self._setup_failsafe(nidaqmx, const, writers, fs.enable_level == "high", fs.watchdog_timeout_s)
        self._wait = C.ClockWait(ai, self.timeout_s)

    def _setup_failsafe(self, nidaqmx: Any, const: Any, writers: Any, enable_high: bool, timeout_s: float) -> None:
        """DO task holding the amplifier's enable line (inhibited until start) and its watchdog."""
        line = self.channels["failsafe"]
        self._enable = enable_high
        do = nidaqmx.Task("puncture-rt-failsafe")
        self._do = do
        do.do_channels.add_do_chan(line)
        do.start()
        self._do_writer = writers.DigitalSingleChannelWriter(do.out_stream, auto_start=False)
        self._do_writer.write_one_sample_one_line(not enable_high, timeout=self.timeout_s)
        types_mod = importlib.import_module("nidaqmx.types")
        inhibit = const.Level.LOW if enable_high else const.Level.HIGH
        wdt = nidaqmx.system.WatchdogTask(self.rig.channels.device, task_name="puncture-rt-watchdog",
                                          timeout=timeout_s)
        self._wdt = wdt
        wdt.cfg_watchdog_do_expir_states([types_mod.DOExpirationState(physical_channel=line,
                                                                      expiration_state=inhibit)])
        # reset four times per timeout
        self._wdt_every = max(1, int(timeout_s * 1e9 / self.period_ns / 4))

    def _start(self) -> None:
        self._started = True
        self._ever_started = True
        self._clocks = 0  # a (re)started AI task counts its samples from 0
        self._ao.start()
        self._ai.start()
        if self._wdt is not None:
            self._wdt.start()
            self._do_writer.write_one_sample_one_line(self._enable, timeout=self.timeout_s)

    def activate(self) -> Status:
        """Lifecycle hook (on_activate), just before the first tick: start AO, then AI, the watchdog,
        and enable the amplifier. The rig writes the safe output right after. Never raises."""
        if self._started:
            return Status.OK
        if not self._open:
            return Status.ERROR
        try:
            self._start()
        except Exception as exc:  # noqa: BLE001 - a hook returns a status
            self.errors += 1
            self.last_error = exc
            return Status.ERROR
        return Status.OK

    def deactivate(self) -> Status:
        """Lifecycle hook (on_deactivate), after the rig wrote the safe output: one period for the AI
        clock to latch it, inhibit the amplifier, stop AO then AI. Safe to call twice; never raises."""
        return Status.OK if self._safe_stop(write=False) else Status.ERROR

    def _safe_stop(self, *, write: bool) -> bool:
        """(Write the safe output,) wait one period, inhibit, stop AO, AI and the watchdog; True if all went."""
        if not self._started:
            return True
        self._started = False
        ok = True
        steps: list[Any] = []
        if write and self._writer is not None:
            steps.append(lambda: self._writer.write_one_sample(self.safe_V, timeout=self.timeout_s))
        steps.append(lambda: time.sleep(self.period_ns * 1e-9))  # the next AI clock latches it
        if self._do_writer is not None:
            steps.append(lambda: self._do_writer.write_one_sample_one_line(not self._enable, timeout=self.timeout_s))
        steps += [task.stop for task in (self._ao, self._ai, self._wdt) if task is not None]
        for step in steps:
            try:
                step()
            except Exception as exc:  # noqa: BLE001 - each step is best effort; the next still runs
                ok = False
                self.last_error = exc
        return ok

    def close(self) -> None:
        """Safe output, one period for it to latch, inhibit, close AO then AI (DI, DO, watchdog), backstop.

        Safe to call twice and after a failed :meth:`open`; never raises.
        """
        was_open = self._open or self._ai is not None or self._ao is not None
        self._open = False
        self._safe_stop(write=True)
        if self._do_writer is not None:  # also when the tasks never started
            try:
                self._do_writer.write_one_sample_one_line(not self._enable, timeout=self.timeout_s)
            except Exception:  # noqa: BLE001 - the watchdog expires on its own if this fails
                pass
        for name in ("_ao", "_ai", "_di", "_do", "_wdt"):
            task = getattr(self, name)
            if task is None:
                continue
            setattr(self, name, None)
            try:
                task.close()
            except Exception:  # noqa: BLE001 - closing is best effort; the driver frees the task anyway
                pass
        self._reader = self._writer = self._di_reader = self._do_writer = self._wait = None
        if was_open and self._nidaqmx is not None:
            self._backstop()

    def _backstop(self) -> None:
        """On-demand write of the safe voltage in a fresh task (AO keeps its last value after clear)."""
        try:
            writers = importlib.import_module("nidaqmx.stream_writers")
            with self._nidaqmx.Task("puncture-rt-ao-safe") as task:
                task.ao_channels.add_ao_voltage_chan(self.channels["command"], min_val=-self.rig.channels.ao_range_V,
                                                     max_val=self.rig.channels.ao_range_V)
                writers.AnalogSingleChannelWriter(task.out_stream, auto_start=True).write_one_sample(
                    self.safe_V, timeout=self.timeout_s)
        except Exception:  # noqa: BLE001 - device gone: nothing more software can do (see docs/realtime.md)
            pass

    # ------------------------------------------------------------------ per cycle
    def wait_sample(self) -> Status:
        """Block until the next AI sample clock; a late clock sets :attr:`missed_clocks` (never raises)."""
        try:
            if not self._started:
                if not self._open or self._ever_started:  # closed, or stopped by deactivate
                    self.missed_clocks = 0
                    self.errors += 1
                    return Status.ERROR
                self._start()  # no activate() before the first tick: start here
            wait = self._wait
            code = wait()  # type: ignore[misc]
            if code < 0 and code not in C.LATE_CODES:
                self.missed_clocks = 0
                self.errors += 1
                self.last_error = DaqError(backend=_BACKEND, reason="DAQmxWaitForNextSampleClock failed", code=code)
                return Status.ERROR
            self._clocks += 1
            missed = 0
            if code in C.LATE_CODES or wait.is_late:  # type: ignore[union-attr]
                self.late_cycles += 1
                try:  # the AI clock's own count says how many edges passed unserved
                    acquired = int(self._ai.in_stream.total_samp_per_chan_acquired)
                except Exception:  # noqa: BLE001 - count the one that isLate guarantees
                    acquired = 0
                missed = max(1, acquired - self._clocks)
                self._clocks = max(acquired, self._clocks + missed)
                self.missed_clocks_total += missed
            self.missed_clocks = missed
            if self._wdt is not None:
                self._wdt_count += 1
                if self._wdt_count >= self._wdt_every:
                    self._wdt_count = 0
                    self._wdt.reset_timer()
        except Exception as exc:  # noqa: BLE001 - the per-cycle contract: a status, never an exception
            self.missed_clocks = 0
            self.errors += 1
            self.last_error = exc
            return Status.ERROR
        return Status.OK

    def read(self, t_ns: int, out: AnalogIn) -> Status:
        """Read the latest force and position voltages and the alarm line (t_ns is the loop's time).

        ERROR before the first :meth:`wait_sample` (a read must not start the AI task implicitly).
        """
        try:
            if not self._started:
                raise RuntimeError("read before the first wait_sample (tasks not started)")
            buf = self._buf
            self._reader.read_one_sample(buf, timeout=self.timeout_s)
            if self._di_reader is not None:
                self._di_reader.read_one_sample_multi_line(self._alarm, timeout=self.timeout_s)
                out.position_alarm = bool(self._alarm[0])
            else:
                out.position_alarm = False
            out.force_V = float(buf[0])
            out.position_V = float(buf[1])
        except Exception as exc:  # noqa: BLE001 - the per-cycle contract: a status, never an exception
            self.errors += 1
            self.last_error = exc
            return Status.ERROR
        out.t_ns = t_ns
        return Status.OK

    def write(self, volts: float) -> Status:
        """Write the amplifier command, DAQ V (output at the next sample clock; ERROR before the first wait)."""
        try:
            if not self._started:
                raise RuntimeError("write before the first wait_sample (tasks not started)")
            self._writer.write_one_sample(float(volts), timeout=self.timeout_s)
        except Exception as exc:  # noqa: BLE001 - the per-cycle contract: a status, never an exception
            self.errors += 1
            self.last_error = exc
            return Status.ERROR
        return Status.OK

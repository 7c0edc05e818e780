"""NI-DAQmx backend: two analog inputs (force, position), one analog output, hardware-timed single point.

Uses the official ``nidaqmx`` package (extra ``nidaq``; versions :data:`SUPPORTED_NIDAQMX`),
imported when the rig is opened, never at module import. Supported devices: PCIe/PXIe
X-series (63xx) and PCI/PCIe/PXI M-series (62xx), which run hardware-timed single point
(HWTSP) on AI and AO. USB devices (USB X- and M-series) and CompactDAQ cannot do HWTSP
and are refused at open with the DAQmx status code.

The 10 kHz cycle, as an NI application engineer would set it up:

* **open** (raises :class:`~puncture_rt.core.errors.HardwareError`, naming the device, task and
  channel): check the nidaqmx version, the device, its HWTSP support, the AI terminal
  configuration and the AI/AO ranges against what the device reports; create the AI task
  (force, position) with the convert clock at the device's maximum rate, the real-time
  properties (late errors become warnings, the warm-up iterations set explicitly, wait
  mode from NI's enum ``WaitMode3``), read back the rate DAQmx accepted; create the AO
  task clocked by the AI task's own sample-clock terminal, its min/max the amplifier's
  commandable interval (so DAQmx itself refuses an out-of-range command); commit both;
  write the safe voltage before anything starts; start the alarm-line DI task; create
  the watchdog (clearing an expiration a previous run left, with a warning that says so),
  the fail-safe line and the heartbeat line.
* **activate** (just before the first tick; the first :meth:`NidaqBackend.wait_sample`
  does it when nobody did): start AO, then AI (the AO waits for the AI clock), the
  watchdog, and enable the amplifier.
* **each tick**: ``DAQmxWaitForNextSampleClock`` (not wrapped by nidaqmx-python;
  :class:`~puncture_rt.hal._nidaq_c.ClockWait`). Missed clocks are counted from the host's
  monotonic clock (the periods since the previous wait returned) and from ``isLate``,
  whichever is more; the first wait is the baseline (the time from AI start to it is not
  a miss). ``TotalSampPerChanAcquired`` is not used: NI defines it as samples transferred,
  and HWTSP has no buffer. Then the watchdog reset (every tick; a failure or a host gap
  longer than its timeout checks ``expired``: an expired watchdog is the hard fault
  ``watchdog_expired``), the heartbeat toggle, one AI read, the alarm line and one AO write.
* **deactivate**: wait one period so the AI clock latches the safe output, inhibit, stop AO,
  then AI and the watchdog.
* **close** (also after an exception; safe twice): the same if still running, close every
  task, then an on-demand safe write in a new task as a backstop.

``read``/``write``/``wait_sample`` never raise (any exception is an ERROR status; the last
one is kept in :attr:`NidaqBackend.last_error`).

**Status: tested against the real nidaqmx Python layer with its C library replaced by a
stub that models DAQmx's behaviour (tests/nidaq_stub.py). It has not been run on NI
hardware; docs/realtime.md ("Bench bring-up") says what the first session must measure.**
"""

from __future__ import annotations

import ctypes
import importlib
import importlib.metadata
import math
import sys
import time
import warnings
from collections.abc import Callable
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

#: the host clock the missed-clock accounting reads (tests inject the stub's virtual clock)
host_clock_ns: Callable[[], int] = time.monotonic_ns

#: the check name of a watchdog expiry (the loop trips it instead of ``hal_write_error``)
WATCHDOG_EXPIRED = "watchdog_expired"

#: terminal configurations each product family's AI accepts (the device's own answer, when
#: it gives one, decides; this table is the fallback and the docs' source)
FAMILY_TERMINALS: dict[int, frozenset[TerminalConfig]] = {
    C.CATEGORY_X_SERIES: frozenset({TerminalConfig.DEFAULT, TerminalConfig.RSE, TerminalConfig.NRSE,
                                    TerminalConfig.DIFFERENTIAL}),
    C.CATEGORY_M_SERIES: frozenset({TerminalConfig.DEFAULT, TerminalConfig.RSE, TerminalConfig.NRSE,
                                    TerminalConfig.DIFFERENTIAL}),
}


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
    ``position_alarm``, ``failsafe``, ``heartbeat``)."""
    ch = rig.channels
    fs = rig.nidaq.failsafe
    hb = rig.nidaq.heartbeat
    return {
        "force": channel_path(ch.device, ch.force_ai),
        "position": channel_path(ch.device, ch.position_ai),
        "command": channel_path(ch.device, ch.command_ao),
        "position_alarm": channel_path(ch.device, ch.position_invalid_di) if ch.position_invalid_di else None,
        "failsafe": channel_path(ch.device, fs.line) if fs is not None else None,
        "heartbeat": channel_path(ch.device, hb.line) if hb is not None else None,
    }


def ao_limits_V(rig: RigConfig) -> tuple[float, float]:
    """The AO task's min and max, DAQ V: the amplifier's commandable interval over its gain.

    DAQmx refuses a write outside them, so a command past the amplifier's limits never
    reaches the amplifier even if the software clamp were wrong.
    """
    lo, hi = rig.output_range_V
    gain = rig.amplifier.gain
    return lo / gain, hi / gain


def _one_line(exc: BaseException) -> str:
    for line in str(exc).strip().splitlines():
        if line.strip() and not line.strip().startswith("Status Code"):
            return line.strip()
    return type(exc).__name__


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


def daq_error(exc: BaseException, *, device: str = "", task: str = "", channel: str = "",
              why: str = "") -> HardwareError:
    """Any failure of a DAQmx call as one line: status code, device, task and channel (``why`` first)."""
    if isinstance(exc, HardwareError):
        return exc
    errors_mod = importlib.import_module("nidaqmx.errors")
    if isinstance(exc, errors_mod.DaqNotFoundError):
        return DaqNotFoundError(backend=_BACKEND, reason="the NI-DAQmx driver is not installed (nidaqmx found "
                                                         "no NI-DAQmx C library; python -m nidaqmx installdriver)")
    code = getattr(exc, "error_code", None)
    reason = f"{why}: {_one_line(exc)}" if why else _one_line(exc)
    return DaqError(backend=_BACKEND, reason=reason, code=int(code) if code is not None else None,
                    device=device, task=task, channel=channel)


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
    clock_ns
        Host monotonic clock for the missed-clock accounting, ns (default
        :data:`host_clock_ns`, ``time.monotonic_ns``).

    Attributes
    ----------
    safe_V
        DAQ output for the amplifier's safe output, V: written before start, on close and by
        the backstop.
    accepted_rate_hz
        Sample-clock rate DAQmx accepted (read back at open), Hz.
    conv_rate_hz
        AI convert rate set at open (the device's maximum for the channel count), Hz.
    late_cycles
        Waits that found at least one clock missed (``isLate`` or the host clock).
    missed_clocks
        Clocks missed before the edge the last wait returned on.
    missed_clocks_total
        Sum of :attr:`missed_clocks` over the run.
    errors
        Per-cycle calls that returned ERROR.
    last_error
        The exception behind the last ERROR (kept, not formatted, in the loop).
    fault_check
        ``"watchdog_expired"`` once the device's watchdog expired, else "".
    fault_hint
        What to do about :attr:`fault_check`, one line.
    watchdog_cleared
        True when open found the device's watchdog expired (a previous run) and cleared it.
    heartbeat_toggles
        Times the heartbeat line was toggled (once per tick while running).
    """

    hardware_paced = True

    def __init__(self, rig: RigConfig, *, period_ns: int = 100_000, timeout_s: float | None = None,
                 clock_ns: Callable[[], int] | None = None) -> None:
        if period_ns <= 0:
            raise HardwareError(backend=_BACKEND, reason=f"period_ns must be positive (got {period_ns})")
        self.rig = rig
        self.period_ns = int(period_ns)
        self.rate_hz = 1e9 / self.period_ns
        self.timeout_s = float(timeout_s if timeout_s is not None else rig.nidaq.timeout_s)
        self.channels = channel_map(rig)
        self.device = rig.channels.device
        amp = AmplifierDriver(rig.amplifier, rig.channels.ao_range_V)
        self.safe_V = amp.to_daq_V(amp.clamp(math.nan))
        self.ao_min_V, self.ao_max_V = ao_limits_V(rig)
        self.accepted_rate_hz = math.nan
        self.conv_rate_hz = math.nan
        self.late_cycles = 0
        self.missed_clocks = 0
        self.missed_clocks_total = 0
        self.errors = 0
        self.last_error: BaseException | None = None
        self.fault_check = ""
        self.fault_hint = ""
        self.watchdog_cleared = False
        self._now_ns = clock_ns if clock_ns is not None else host_clock_ns
        self._nidaqmx: Any = None
        self._ai: Any = None
        self._ao: Any = None
        self._di: Any = None
        self._do: Any = None
        self._hb: Any = None
        self._wdt: Any = None
        self._reader: Any = None
        self._writer: Any = None
        self._di_reader: Any = None
        self._do_writer: Any = None
        self._hb_writer: Any = None
        self._hb_level = False
        self._hb_write: C.LineWrite | None = None
        self._wdt_reset: C.WatchdogReset | None = None
        self.heartbeat_toggles = 0
        self._wait: C.ClockWait | None = None
        self._buf: Any = None
        self._alarm: Any = None
        self._waits = 0
        self._t_prev_ns = 0
        self._t_reset_ns = 0
        self._wdt_timeout_ns = 0
        self._started = False
        self._ever_started = False
        self._open = False
        self._enable = True
        self._where: tuple[str, str] = ("", "")  # (task, channel) of the setup step running
        self._filter: Any = None
        self._switch_interval_s: float | None = None

    # ------------------------------------------------------------------ setup
    def open(self) -> None:
        """Check driver and device, create, configure and commit the tasks; write the safe output.

        The tasks start on :meth:`activate` (or the first :meth:`wait_sample`). Raises
        HardwareError (DaqError with the DAQmx status code, device, task and channel when a
        DAQmx call failed).
        """
        nidaqmx = _import_nidaqmx()
        self._nidaqmx = nidaqmx
        self._install_warning_filter()
        unsupported = ""
        try:
            self._at("", "")
            unsupported = self._check_device(nidaqmx)
            self._create_tasks(nidaqmx)
            self._open = True
        except BaseException as exc:
            where = self._where
            self.close()
            if isinstance(exc, Exception):
                raise self._as_daq_error(exc, where, unsupported) from None
            raise

    def _at(self, task: str, channel: str | None = "") -> None:
        """Name the setup step now running (for the error message)."""
        self._where = (task, channel or "")

    def _as_daq_error(self, exc: BaseException, where: tuple[str, str], why: str = "") -> HardwareError:
        """Any failure during setup as one line: DAQmx status code, device, task and channel."""
        return daq_error(exc, device=self.device, task=where[0], channel=where[1], why=why)

    def _install_warning_filter(self) -> None:
        """Hide the late warnings (counted by the wait) while this backend is open; removed at close."""
        if self._filter is not None:
            return
        warnings.filterwarnings("ignore", message=_LATE_WARNING_RE,
                                category=importlib.import_module("nidaqmx.errors").DaqWarning)
        self._filter = warnings.filters[0]

    def _remove_warning_filter(self) -> None:
        entry, self._filter = self._filter, None
        if entry is None:
            return
        filters: list[Any] = warnings.filters  # type: ignore[assignment]  # a list at runtime
        try:
            filters.remove(entry)
        except ValueError:  # someone reset the filters meanwhile: nothing of ours is left
            return
        mutated = getattr(warnings, "_filters_mutated", None)
        if mutated is not None:  # invalidate the warnings module's cache, as filterwarnings does
            mutated()

    def _check_device(self, nidaqmx: Any) -> str:
        """Device present, terminal configuration and ranges valid; returns why it cannot do HWTSP
        ("" when its sample modes include it)."""
        device = self.device
        names = list(nidaqmx.system.System.local().devices.device_names)
        if device not in names:
            raise DaqError(backend=_BACKEND, reason=f"device {device!r} not found (devices: {', '.join(names) or 'none'})")
        dev = nidaqmx.system.Device(device)
        product = str(dev.product_type)
        self._check_terminal(nidaqmx, dev, product)
        self._check_ranges(dev, product)
        try:
            ai_modes = {m.value for m in dev.ai_samp_modes}
            ao_modes = {m.value for m in dev.ao_samp_modes}
        except Exception:  # noqa: BLE001 - an older driver without these properties: the commit decides
            return ""
        missing = [k for k, modes in (("AI", ai_modes), ("AO", ao_modes)) if C.HWTSP not in modes]
        if not missing:
            return ""
        return (f"device {device!r} ({product}) has no hardware-timed single point on "
                f"{'/'.join(missing)}; use a PCIe/PXIe X-series (or PCI/PXI M-series) board")

    def _check_terminal(self, nidaqmx: Any, dev: Any, product: str) -> None:
        """The rig's AI terminal configuration is one the device (else its family) accepts."""
        term = self.rig.channels.ai_terminal
        if term is TerminalConfig.DEFAULT:
            return
        want = _NI_TERMINAL[term]
        for key in ("force", "position"):
            phys = str(self.channels[key])
            try:
                allowed = {m.name for m in nidaqmx.system.PhysicalChannel(phys).ai_term_cfgs}
            except Exception:  # noqa: BLE001 - no answer from the device: the family table decides
                try:
                    category = int(dev.product_category.value)
                except Exception:  # noqa: BLE001 - unknown family: DAQmx decides at commit
                    return
                family = FAMILY_TERMINALS.get(category)
                allowed = {_NI_TERMINAL[t] for t in family} if family is not None else {want}
            if want not in allowed:
                raise DaqError(backend=_BACKEND, device=self.device, channel=phys,
                               reason=f"channels.ai_terminal = {term.value!r} is not supported by {product} "
                                      f"(it accepts {', '.join(sorted(allowed)).lower()})")

    def _check_ranges(self, dev: Any, product: str) -> None:
        """channels.ai_range_V / ao_range_V within the device's largest AI / AO range."""
        ch = self.rig.channels
        for what, field, value, attr in (("AI", "ai_range_V", ch.ai_range_V, "ai_voltage_rngs"),
                                         ("AO", "ao_range_V", ch.ao_range_V, "ao_voltage_rngs")):
            try:
                ranges = [abs(float(v)) for v in getattr(dev, attr)]
            except Exception:  # noqa: BLE001 - no answer: DAQmx refuses a bad range at commit
                continue
            if ranges and value > max(ranges) + 1e-9:
                raise DaqError(backend=_BACKEND, device=self.device,
                               reason=f"channels.{field} = ±{value:g} V exceeds {product}'s largest {what} "
                                      f"range ±{max(ranges):g} V")

    def _create_tasks(self, nidaqmx: Any) -> None:
        """The AI and AO tasks (HWTSP, AO on the AI clock), the DI alarm task, watchdog, fail-safe, heartbeat."""
        import numpy as np

        const = importlib.import_module("nidaqmx.constants")
        readers = importlib.import_module("nidaqmx.stream_readers")
        writers = importlib.import_module("nidaqmx.stream_writers")
        lib = importlib.import_module("nidaqmx._lib")
        ch = self.rig.channels
        opts = self.rig.nidaq
        single = const.AcquisitionType.HW_TIMED_SINGLE_POINT
        true = lib.c_bool32(True)  # bool32, as nidaqmx's own bool setters pass
        self._at("puncture-rt-ai")
        ai = nidaqmx.Task("puncture-rt-ai")
        self._ai = ai
        terminal = getattr(const.TerminalConfiguration, _NI_TERMINAL[ch.ai_terminal])
        for key in ("force", "position"):
            self._at("puncture-rt-ai", self.channels[key])
            ai.ai_channels.add_ai_voltage_chan(self.channels[key], terminal_config=terminal,
                                               min_val=-ch.ai_range_V, max_val=ch.ai_range_V)
        self._at("puncture-rt-ai")
        ai.timing.cfg_samp_clk_timing(self.rate_hz, sample_mode=single)
        # convert clock at the device's fastest: the read completes soonest after the edge
        # (DAQmx's default adds ~10 µs settling per channel; docs/realtime.md argues the settling)
        ai.timing.ai_conv_rate = float(ai.timing.ai_conv_max_rate)
        self.conv_rate_hz = float(ai.timing.ai_conv_rate)
        C.set_real_time(ai, C.RT_CONV_LATE_ERRORS_TO_WARNINGS, true)
        C.set_real_time(ai, C.RT_NUM_OF_WARMUP_ITERS, ctypes.c_uint32(opts.warmup_iters))
        C.set_real_time(ai, C.RT_WAIT_FOR_NEXT_SAMP_CLK_WAIT_MODE, ctypes.c_int32(C.WAIT_MODE_VALUE[opts.wait_mode]))
        ai.control(const.TaskMode.TASK_COMMIT)
        accepted = float(ai.timing.samp_clk_rate)
        self.accepted_rate_hz = accepted
        if abs(accepted - self.rate_hz) > 1e-6 * self.rate_hz:
            raise DaqError(backend=_BACKEND, device=self.device, task="puncture-rt-ai",
                           reason=f"DAQmx accepted a {accepted:.6g} Hz sample clock for the "
                                  f"{self.rate_hz:.6g} Hz loop; choose a rate the timebase divides")
        clock_term = str(ai.timing.samp_clk_term)
        self._at("puncture-rt-ao", self.channels["command"])
        ao = nidaqmx.Task("puncture-rt-ao")
        self._ao = ao
        ao.ao_channels.add_ao_voltage_chan(self.channels["command"], min_val=self.ao_min_V, max_val=self.ao_max_V)
        self._at("puncture-rt-ao")
        ao.timing.cfg_samp_clk_timing(accepted, source=clock_term, sample_mode=single)
        C.set_real_time(ao, C.RT_CONV_LATE_ERRORS_TO_WARNINGS, true)
        ao.control(const.TaskMode.TASK_COMMIT)
        self._writer = writers.AnalogSingleChannelWriter(ao.out_stream, auto_start=False)
        self._writer.write_one_sample(self.safe_V, timeout=self.timeout_s)  # latched by the first AI clock
        self._reader = readers.AnalogMultiChannelReader(ai.in_stream)
        self._reader.verify_array_shape = False
        self._buf = np.zeros(2, dtype=np.float64)
        if self.channels["position_alarm"]:
            self._at("puncture-rt-di", self.channels["position_alarm"])
            di = nidaqmx.Task("puncture-rt-di")
            self._di = di
            di.di_channels.add_di_chan(self.channels["position_alarm"])
            di.start()  # on demand; a started task reads without an implicit start/stop per call
            self._di_reader = readers.DigitalSingleChannelReader(di.in_stream)
            self._di_reader.verify_array_shape = False
            self._alarm = np.zeros(1, dtype=bool)
        if opts.failsafe is not None or opts.heartbeat is not None:
            self._setup_lines(nidaqmx, const, writers)
        self._at("puncture-rt-ai")
        self._wait = C.ClockWait(ai, self.timeout_s)

    def _setup_lines(self, nidaqmx: Any, const: Any, writers: Any) -> None:
        """Watchdog first (clearing an old expiration), then the fail-safe and heartbeat DO tasks."""
        opts = self.rig.nidaq
        fs, hb = opts.failsafe, opts.heartbeat
        if hb is not None and hb.timeout_s < 2 * self.period_ns * 1e-9:
            raise HardwareError(backend=_BACKEND, reason=f"nidaq.heartbeat.timeout_s = {hb.timeout_s:g} s is under "
                                                         f"two loop periods ({2 * self.period_ns / 1e3:g} µs): "
                                                         "the monostable would drop on every tick")
        if fs is not None:
            self._setup_watchdog(nidaqmx, const, fs.watchdog_timeout_s, fs.enable_level == "high")
            line = str(self.channels["failsafe"])
            self._at("puncture-rt-failsafe", line)
            do = nidaqmx.Task("puncture-rt-failsafe")
            self._do = do
            do.do_channels.add_do_chan(line)
            do.start()
            self._do_writer = writers.DigitalSingleChannelWriter(do.out_stream, auto_start=False)
            self._do_writer.write_one_sample_one_line(not self._enable, timeout=self.timeout_s)
        if hb is not None:
            line = str(self.channels["heartbeat"])
            self._at("puncture-rt-heartbeat", line)
            task = nidaqmx.Task("puncture-rt-heartbeat")
            self._hb = task
            task.do_channels.add_do_chan(line)
            task.start()
            self._hb_writer = writers.DigitalSingleChannelWriter(task.out_stream, auto_start=False)
            self._hb_level = False
            self._hb_writer.write_one_sample_one_line(False, timeout=self.timeout_s)
            self._hb_write = C.LineWrite(task, self.timeout_s)  # per tick: direct, preallocated

    def _setup_watchdog(self, nidaqmx: Any, const: Any, timeout_s: float, enable_high: bool) -> None:
        """The device watchdog: on expiry it drives the fail-safe (and heartbeat) lines to inhibit/low."""
        types_mod = importlib.import_module("nidaqmx.types")
        self._enable = enable_high
        inhibit = const.Level.LOW if enable_high else const.Level.HIGH
        self._at("puncture-rt-watchdog", self.channels["failsafe"])
        wdt = nidaqmx.system.WatchdogTask(self.device, task_name="puncture-rt-watchdog", timeout=timeout_s)
        self._wdt = wdt
        # An expiration a previous run left (a killed process, a host stall) blocks every DO
        # write with -200678 until cleared. ``expired`` reads only on a running task: start,
        # look, clear, stop (milliseconds, far below any useful timeout).
        wdt.start()
        if bool(wdt.expired):
            wdt.clear_expiration()
            self.watchdog_cleared = True
        wdt.stop()
        states = [types_mod.DOExpirationState(physical_channel=self.channels["failsafe"], expiration_state=inhibit)]
        if self.channels["heartbeat"]:
            states.append(types_mod.DOExpirationState(physical_channel=self.channels["heartbeat"],
                                                      expiration_state=const.Level.LOW))
        wdt.cfg_watchdog_do_expir_states(states)
        self._wdt_timeout_ns = round(timeout_s * 1e9)
        self._wdt_reset = C.WatchdogReset(wdt)  # per tick: direct, no allocation

    def notes(self) -> list[str]:
        """What the run summary should say about this backend (a cleared expiration, a fault's hint)."""
        out = []
        if self.watchdog_cleared:
            out.append(f"nidaq: the watchdog of {self.device} had expired (a previous run was killed or stalled); "
                       "cleared at open before the amplifier was enabled")
        if self.fault_hint:
            out.append(f"nidaq: {self.fault_hint}")
        return out

    def _start(self) -> None:
        self._started = True
        self._ever_started = True
        self._waits = 0
        self._ao.start()  # AO first: it waits for the AI clock, so it latches from the first edge
        self._ai.start()
        if self._wdt is not None:
            self._wdt.start()
            self._t_reset_ns = self._now_ns()
            self._do_writer.write_one_sample_one_line(self._enable, timeout=self.timeout_s)
        # the wait releases the GIL; any other Python thread could hold it for a switch interval
        # (5 ms by default) before the loop gets it back: bound that to one period
        if self._switch_interval_s is None:
            self._switch_interval_s = sys.getswitchinterval()
            sys.setswitchinterval(max(self.period_ns * 1e-9, 1e-6))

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
        self._restore_switch_interval()
        return ok

    def _restore_switch_interval(self) -> None:
        saved, self._switch_interval_s = self._switch_interval_s, None
        if saved is not None:
            sys.setswitchinterval(saved)

    def close(self) -> None:
        """Safe output, one period for it to latch, inhibit, close every task, backstop.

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
        for name in ("_ao", "_ai", "_di", "_do", "_hb", "_wdt"):
            task = getattr(self, name)
            if task is None:
                continue
            setattr(self, name, None)
            try:
                task.close()
            except Exception:  # noqa: BLE001 - closing is best effort; the driver frees the task anyway
                pass
        self._reader = self._writer = self._di_reader = self._do_writer = self._hb_writer = self._wait = None
        self._hb_write = self._wdt_reset = None
        if was_open and self._nidaqmx is not None:
            self._backstop()
        self._remove_warning_filter()

    def _backstop(self) -> None:
        """On-demand write of the safe voltage in a fresh task (AO keeps its last value after clear)."""
        try:
            writers = importlib.import_module("nidaqmx.stream_writers")
            with self._nidaqmx.Task("puncture-rt-ao-safe") as task:
                task.ao_channels.add_ao_voltage_chan(self.channels["command"], min_val=self.ao_min_V,
                                                     max_val=self.ao_max_V)
                writers.AnalogSingleChannelWriter(task.out_stream, auto_start=True).write_one_sample(
                    self.safe_V, timeout=self.timeout_s)
        except Exception:  # noqa: BLE001 - device gone: nothing more software can do (see docs/realtime.md)
            pass

    # ------------------------------------------------------------------ per cycle
    def wait_sample(self) -> Status:
        """Block until the next AI sample clock; count the clocks missed before it (never raises).

        ``missed_clocks`` is the larger of ``isLate`` (at least one) and the host clock's count,
        ``floor((now - previous return) / period) - 1`` (never more than were missed: each
        return comes at or after its edge). The first wait after start is the baseline.
        """
        try:
            if not self._started:
                if not self._open or self._ever_started:  # closed, or stopped by deactivate
                    self.missed_clocks = 0
                    self.errors += 1
                    return Status.ERROR
                self._start()  # no activate() before the first tick: start here
            wait = self._wait
            code = wait()  # type: ignore[misc]
            now = self._now_ns()
            if code < 0 and code not in C.LATE_CODES:
                self.missed_clocks = 0
                self.errors += 1
                self.last_error = DaqError(backend=_BACKEND, reason="DAQmxWaitForNextSampleClock failed", code=code,
                                           device=self.device, task="puncture-rt-ai")
                return Status.ERROR
            missed = 0
            if self._waits:
                host = (now - self._t_prev_ns) // self.period_ns - 1
                late = 1 if (code in C.LATE_CODES or wait.is_late) else 0  # type: ignore[union-attr]
                missed = host if host > late else late
                if missed:
                    self.late_cycles += 1
                    self.missed_clocks_total += missed
            self._waits += 1
            self._t_prev_ns = now
            self.missed_clocks = missed
            if self._wdt is not None and not self._reset_watchdog(now):
                return Status.ERROR
            hb = self._hb_write
            if hb is not None:
                self._hb_level = not self._hb_level
                code = hb(self._hb_level)
                if code < 0:
                    self.errors += 1
                    self.last_error = DaqError(backend=_BACKEND, reason="heartbeat write failed", code=code,
                                               device=self.device, task="puncture-rt-heartbeat",
                                               channel=str(self.channels["heartbeat"]))
                    return Status.ERROR  # the monostable drops: the amplifier is inhibited
                self.heartbeat_toggles += 1
        except Exception as exc:  # noqa: BLE001 - the per-cycle contract: a status, never an exception
            self.missed_clocks = 0
            self.errors += 1
            self.last_error = exc
            return Status.ERROR
        return Status.OK

    def _reset_watchdog(self, now: int) -> bool:
        """Reset the device watchdog; False (and the ``watchdog_expired`` fault) once it expired.

        A failed reset, or a host gap since the last reset longer than the watchdog's timeout,
        asks the device whether it expired.
        """
        if self.fault_check:
            return False
        gap = now - self._t_reset_ns
        code = self._wdt_reset()  # type: ignore[misc]
        failed = None if code >= 0 else DaqError(backend=_BACKEND, reason="watchdog reset failed", code=code,
                                                 device=self.device, task="puncture-rt-watchdog")
        self._t_reset_ns = now
        if failed is None and gap <= self._wdt_timeout_ns:
            return True
        try:
            expired = bool(self._wdt.expired)
        except Exception:  # noqa: BLE001 - cannot tell: a failed reset counts as expired, a late one not
            expired = failed is not None
        if expired:
            self._watchdog_expired(gap)
            return False
        if failed is not None:
            self.errors += 1
            self.last_error = failed
            return False
        return True

    def expire_watchdog(self, sleep: Callable[[float], None]) -> bool:
        """``hw check``: stop resetting the running watchdog for twice its timeout; True if the device
        then reports it expired (its lines driven to their expiration states). Clears it after."""
        if self._wdt is None or not self._started:
            return False
        sleep(2 * self._wdt_timeout_ns * 1e-9)
        expired = bool(self._wdt.expired)
        if expired:
            self._wdt.clear_expiration()
        return expired

    def _watchdog_expired(self, gap_ns: int) -> None:
        timeout_ms = self._wdt_timeout_ns / 1e6
        self.fault_check = WATCHDOG_EXPIRED
        self.fault_hint = (f"the DAQmx watchdog of {self.device} expired (no reset for {gap_ns / 1e6:.3g} ms, "
                           f"timeout {timeout_ms:g} ms): the fail-safe line inhibited the amplifier; find the host "
                           "stall (puncture-rt latency) or raise nidaq.failsafe.watchdog_timeout_s; the next open "
                           "clears the expiration")
        self.errors += 1
        self.last_error = DaqError(backend=_BACKEND, reason=self.fault_hint, device=self.device,
                                   task="puncture-rt-watchdog")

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
        """Write the amplifier command, DAQ V (output at the next sample clock; ERROR before the first wait).

        After a watchdog expiry the write is still made (the loop writes the safe output) but
        returns ERROR, so the loop trips :attr:`fault_check`.
        """
        try:
            if not self._started:
                raise RuntimeError("write before the first wait_sample (tasks not started)")
            self._writer.write_one_sample(float(volts), timeout=self.timeout_s)
        except Exception as exc:  # noqa: BLE001 - the per-cycle contract: a status, never an exception
            self.errors += 1
            self.last_error = exc
            return Status.ERROR
        return Status.ERROR if self.fault_check else Status.OK

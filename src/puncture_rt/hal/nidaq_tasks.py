"""Creating the NI-DAQmx tasks at open: AI and AO (HWTSP, AO on the AI clock), the DI alarm, watchdog and lines.

:class:`NidaqTaskSetup` is the open-time half of :class:`~puncture_rt.hal.nidaq.NidaqBackend`
(a base class of it): it creates and commits the tasks and keeps their handles on the
backend, where the per-cycle calls and close find them. Each step names itself (``_at``) so
that a failed DAQmx call is reported with its task and channel.
"""

from __future__ import annotations

import ctypes
import importlib
from typing import Any

from puncture_rt.config.rig import RigConfig
from puncture_rt.core.errors import DaqError, HardwareError
from puncture_rt.hal import _nidaq_c as C
from puncture_rt.hal.nidaq_channels import NI_TERMINAL

_BACKEND = "nidaq"


class NidaqTaskSetup:
    """The task creation of :class:`~puncture_rt.hal.nidaq.NidaqBackend` (see there for the attributes)."""

    rig: RigConfig
    period_ns: int
    rate_hz: float
    timeout_s: float
    channels: dict[str, str | None]
    device: str
    safe_V: float
    ao_min_V: float
    ao_max_V: float
    accepted_rate_hz: float
    conv_rate_hz: float
    watchdog_cleared: bool
    _ai: Any
    _ao: Any
    _di: Any
    _do: Any
    _hb: Any
    _wdt: Any
    _reader: Any
    _writer: Any
    _di_reader: Any
    _do_writer: Any
    _hb_writer: Any
    _hb_level: bool
    _hb_write: C.LineWrite | None
    _wdt_reset: C.WatchdogReset | None
    _wait: C.ClockWait | None
    _buf: Any
    _alarm: Any
    _wdt_timeout_ns: int
    _enable: bool
    _where: tuple[str, str]

    def _at(self, task: str, channel: str | None = "") -> None:
        """Name the setup step now running (for the error message)."""
        self._where = (task, channel or "")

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
        terminal = getattr(const.TerminalConfiguration, NI_TERMINAL[ch.ai_terminal])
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

"""NI-DAQmx backend: two analog inputs (force, position), one analog output, hardware-timed.

Uses the official ``nidaqmx`` package (optional extra ``nidaq``), imported when the rig is
opened, never at module import. Both tasks run in hardware-timed single-point mode
(``AcquisitionType.HW_TIMED_SINGLE_POINT``) at the control rate; the AO task is clocked
from the AI task's sample clock (``/<device>/ai/SampleClock``), so input and output
share one clock. The loop is paced by :meth:`NidaqBackend.wait_sample`
(``Task.wait_for_next_sample_clock``), which also reports late cycles.

Channel names in the rig file are short (``ai0``) and joined with ``channels.device``
(``Dev1/ai0``); a name that already contains ``/`` is used as written.

**Status: written against the nidaqmx documentation and tested only with a fake
``nidaqmx`` module. It has not been run on NI hardware.**
"""

from __future__ import annotations

import importlib
from typing import Any

from puncture_rt.config.rig import RigConfig, TerminalConfig
from puncture_rt.errors import HardwareError
from puncture_rt.hal.base import AnalogIn, DaqBackend, Status

_BACKEND = "nidaq"
_LOCAL_PREFIXES = ("ai", "ao", "port", "ctr", "pfi")


def channel_path(device: str, name: str) -> str:
    """Physical channel for ``name`` on ``device``: ``("Dev1", "ai0") -> "Dev1/ai0"``.

    Digital lines get the device too (``"port0/line0" -> "Dev1/port0/line0"``). A name whose
    first part is a device (``"Dev2/ai3"``, ``"cDAQ1Mod1/ai0"``) is returned as is.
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
    ``position_alarm``, ``sample_clock``)."""
    ch = rig.channels
    return {
        "force": channel_path(ch.device, ch.force_ai),
        "position": channel_path(ch.device, ch.position_ai),
        "command": channel_path(ch.device, ch.command_ao),
        "position_alarm": channel_path(ch.device, ch.position_invalid_di) if ch.position_invalid_di else None,
        "sample_clock": f"/{ch.device}/ai/SampleClock",
    }


def _import_nidaqmx() -> Any:
    try:
        return importlib.import_module("nidaqmx")
    except ImportError:
        raise HardwareError(backend=_BACKEND, reason="the 'nidaqmx' package is not installed "
                                                     "(pip install 'puncture-rt[nidaq]', and the NI-DAQmx driver)") from None


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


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
        Rig description (channels and ranges).
    period_ns
        Control period, ns (the sample clock rate is 1e9/period_ns).
    timeout_s
        Timeout of each wait/read/write, s.

    Attributes
    ----------
    late_cycles
        Times ``wait_for_next_sample_clock`` reported the loop late.
    """

    hardware_paced = True

    def __init__(self, rig: RigConfig, *, period_ns: int = 100_000, timeout_s: float = 0.01) -> None:
        if period_ns <= 0:
            raise HardwareError(backend=_BACKEND, reason=f"period_ns must be positive (got {period_ns})")
        self.rig = rig
        self.period_ns = int(period_ns)
        self.rate_hz = 1e9 / self.period_ns
        self.timeout_s = timeout_s
        self.channels = channel_map(rig)
        self.late_cycles = 0
        self._ai: Any = None
        self._ao: Any = None
        self._di: Any = None
        self._reader: Any = None
        self._writer: Any = None
        self._buf: Any = None
        self._err: Any = Exception

    # ------------------------------------------------------------------ setup
    def open(self) -> None:
        """Check driver and device, create and start the AI/AO (and DI) tasks. Raises HardwareError."""
        nidaqmx = _import_nidaqmx()
        errors = importlib.import_module("nidaqmx.errors")
        self._err = errors.DaqError
        not_found = getattr(errors, "DaqNotFoundError", None)
        try:
            self._check_device(nidaqmx)
            self._create_tasks(nidaqmx)
        except HardwareError:
            self.close()
            raise
        except Exception as exc:  # noqa: BLE001 - any driver failure becomes one HardwareError line
            self.close()
            if not_found is not None and isinstance(exc, not_found):
                raise HardwareError(backend=_BACKEND, reason="the NI-DAQmx driver is not installed") from None
            raise HardwareError(backend=_BACKEND, reason=_one_line(exc)) from None

    def _check_device(self, nidaqmx: Any) -> None:
        device = self.rig.channels.device
        names = [d.name for d in nidaqmx.system.System.local().devices]
        if device not in names:
            raise HardwareError(backend=_BACKEND, reason=f"device {device!r} not found "
                                                         f"(devices: {', '.join(names) or 'none'})")

    def _create_tasks(self, nidaqmx: Any) -> None:
        import numpy as np

        const = importlib.import_module("nidaqmx.constants")
        stream_readers = importlib.import_module("nidaqmx.stream_readers")
        stream_writers = importlib.import_module("nidaqmx.stream_writers")
        ch = self.rig.channels
        single = const.AcquisitionType.HW_TIMED_SINGLE_POINT
        ai = nidaqmx.Task("puncture-rt-ai")
        self._ai = ai
        terminal = getattr(const.TerminalConfiguration, _NI_TERMINAL[ch.ai_terminal])
        for key in ("force", "position"):
            ai.ai_channels.add_ai_voltage_chan(self.channels[key], terminal_config=terminal,
                                               min_val=-ch.ai_range_V, max_val=ch.ai_range_V)
        ai.timing.cfg_samp_clk_timing(self.rate_hz, sample_mode=single)
        ao = nidaqmx.Task("puncture-rt-ao")
        self._ao = ao
        ao.ao_channels.add_ao_voltage_chan(self.channels["command"], min_val=-ch.ao_range_V, max_val=ch.ao_range_V)
        ao.timing.cfg_samp_clk_timing(self.rate_hz, source=self.channels["sample_clock"], sample_mode=single)
        if self.channels["position_alarm"]:
            di = nidaqmx.Task("puncture-rt-di")
            self._di = di
            di.di_channels.add_di_chan(self.channels["position_alarm"])
        self._reader = stream_readers.AnalogMultiChannelReader(ai.in_stream)
        self._writer = stream_writers.AnalogSingleChannelWriter(ao.out_stream)
        self._buf = np.zeros(2, dtype=np.float64)
        ao.start()
        ai.start()

    def close(self) -> None:
        """Stop and clear the tasks; safe to call twice."""
        for name in ("_ai", "_ao", "_di"):
            task = getattr(self, name)
            if task is None:
                continue
            setattr(self, name, None)
            try:
                task.close()
            except Exception:  # noqa: BLE001 - closing is best effort; the driver frees the task anyway
                pass

    # ------------------------------------------------------------------ per cycle
    def wait_sample(self) -> Status:
        """Block until the next AI sample clock edge; count late cycles."""
        try:
            if self._ai.wait_for_next_sample_clock(timeout=self.timeout_s):
                self.late_cycles += 1
        except self._err:
            return Status.ERROR
        return Status.OK

    def read(self, t_ns: int, out: AnalogIn) -> Status:
        """Read the latest force and position voltages (t_ns is the loop's time)."""
        try:
            self._reader.read_one_sample(self._buf, timeout=self.timeout_s)
            alarm = bool(self._di.read()) if self._di is not None else False
        except self._err:
            return Status.ERROR
        out.force_V = float(self._buf[0])
        out.position_V = float(self._buf[1])
        out.position_alarm = alarm
        out.t_ns = t_ns
        return Status.OK

    def write(self, volts: float) -> Status:
        """Write the amplifier command, DAQ V."""
        try:
            self._writer.write_one_sample(float(volts), timeout=self.timeout_s)
        except self._err:
            return Status.ERROR
        return Status.OK

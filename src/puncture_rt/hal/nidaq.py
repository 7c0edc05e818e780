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

import importlib
import importlib.metadata
import math
import sys
import time
from collections.abc import Callable
from typing import Any

from puncture_rt.config.rig import RigConfig
from puncture_rt.core.errors import DaqError, HardwareError
from puncture_rt.hal import _nidaq_c as C
from puncture_rt.hal.base import AnalogIn, DaqBackend, Status
from puncture_rt.hal.drivers import AmplifierDriver
from puncture_rt.hal.nidaq_channels import FAMILY_TERMINALS, ao_limits_V, channel_map, channel_path
from puncture_rt.hal.nidaq_device import check_device
from puncture_rt.hal.nidaq_driver import (SUPPORTED_NIDAQMX, daq_error, hide_late_warnings, import_nidaqmx,
                                          show_late_warnings)
from puncture_rt.hal.nidaq_tasks import NidaqTaskSetup

__all__ = ["FAMILY_TERMINALS", "SUPPORTED_NIDAQMX", "WATCHDOG_EXPIRED", "NidaqBackend", "ao_limits_V",
           "channel_map", "channel_path", "daq_error", "host_clock_ns", "import_nidaqmx"]

_BACKEND = "nidaq"

#: the host clock the missed-clock accounting reads (tests inject the stub's virtual clock)
host_clock_ns: Callable[[], int] = time.monotonic_ns

#: the check name of a watchdog expiry (the loop trips it instead of ``hal_write_error``)
WATCHDOG_EXPIRED = "watchdog_expired"


class NidaqBackend(NidaqTaskSetup, DaqBackend):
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
        nidaqmx = import_nidaqmx()
        self._nidaqmx = nidaqmx
        self._install_warning_filter()
        unsupported = ""
        try:
            self._at("", "")
            unsupported = check_device(nidaqmx, self.rig, self.channels)
            self._create_tasks(nidaqmx)
            self._open = True
        except BaseException as exc:
            where = self._where
            self.close()
            if isinstance(exc, Exception):
                raise self._as_daq_error(exc, where, unsupported) from None
            raise

    def _as_daq_error(self, exc: BaseException, where: tuple[str, str], why: str = "") -> HardwareError:
        """Any failure during setup as one line: DAQmx status code, device, task and channel."""
        return daq_error(exc, device=self.device, task=where[0], channel=where[1], why=why)

    def _install_warning_filter(self) -> None:
        """Hide the late warnings (counted by the wait) while this backend is open; removed at close."""
        if self._filter is None:
            self._filter = hide_late_warnings()

    def _remove_warning_filter(self) -> None:
        entry, self._filter = self._filter, None
        if entry is not None:
            show_late_warnings(entry)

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

"""NI-DAQmx device tools: the devices the driver sees (``daq list``) and the pre-closed-loop check (``hw check``).

:func:`list_devices` answers what NI MAX would: product, serial, channels and whether the
device can run hardware-timed single point (HWTSP), which the loop needs on AI and AO.

:func:`hw_check` runs the rig's tasks exactly as ``run`` does, but writes only the safe
voltage: for ``duration_s`` it reads both sensors every tick, then checks offsets, noise
and ranges against the rig file, that no clock was missed, the alarm line, the heartbeat
and (when configured) that the device watchdog really expires and inhibits the fail-safe
line. Optionally the AO is read back on an AI channel wired to it (amplifier
disconnected). The result is a pass/fail table to read before the first closed loop.
Nothing here has run on a real card (docs/realtime.md, "Bench bring-up").
"""

from __future__ import annotations

import importlib
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from puncture_rt.config.rig import RigConfig
from puncture_rt.hal import _nidaq_c as C
from puncture_rt.hal.base import AnalogIn, Status
from puncture_rt.hal.nidaq import NidaqBackend
from puncture_rt.hal.nidaq_channels import channel_path
from puncture_rt.hal.nidaq_driver import daq_error, import_nidaqmx

CheckStatus = Literal["pass", "fail", "skip"]

#: ProductCategory values by name (NI's enum ProductCategory, the ones a user meets here)
_CATEGORY_NAMES = {C.CATEGORY_X_SERIES: "X Series DAQ", C.CATEGORY_M_SERIES: "M Series DAQ",
                   C.CATEGORY_USB: "USB DAQ", 14642: "E Series DAQ", 14658: "CompactDAQ chassis",
                   14659: "C Series module"}


@dataclass(frozen=True)
class DeviceInfo:
    """One NI-DAQmx device as the driver reports it."""

    name: str
    product_type: str
    category: str
    serial: str          # hex, as NI MAX shows it
    simulated: bool      # an NI MAX simulated device
    ai: tuple[str, ...]
    ao: tuple[str, ...]
    do_lines: tuple[str, ...]
    hwtsp_ai: bool
    hwtsp_ao: bool

    @property
    def hwtsp(self) -> bool:
        """The loop can run on it: HWTSP on both AI and AO."""
        return self.hwtsp_ai and self.hwtsp_ao

    def to_dict(self) -> dict[str, Any]:
        """JSON form (``daq list --json``)."""
        return {**asdict(self), "ai": list(self.ai), "ao": list(self.ao), "do_lines": list(self.do_lines),
                "hwtsp": self.hwtsp}


def _safe(get: Callable[[], Any], default: Any) -> Any:
    """A device property, or ``default`` when this driver or device does not answer it."""
    try:
        return get()
    except Exception:  # noqa: BLE001 - an older driver or a device without the property
        return default


def list_devices() -> list[DeviceInfo]:
    """Every device the NI-DAQmx driver sees. Raises HardwareError (no package, no driver)."""
    nidaqmx = import_nidaqmx()
    try:
        names = list(nidaqmx.system.System.local().devices.device_names)
        out = []
        for name in names:
            dev = nidaqmx.system.Device(name)
            category = _safe(lambda: int(dev.product_category.value), -1)
            ai_modes = _safe(lambda: {m.value for m in dev.ai_samp_modes}, set())
            ao_modes = _safe(lambda: {m.value for m in dev.ao_samp_modes}, set())
            out.append(DeviceInfo(
                name=name, product_type=str(dev.product_type),
                category=_CATEGORY_NAMES.get(category, f"category {category}"),
                serial=f"{int(_safe(lambda: dev.serial_num, 0)):X}",
                simulated=bool(_safe(lambda: dev.is_simulated, False)),
                ai=tuple(_safe(lambda: dev.ai_physical_chans.channel_names, [])),
                ao=tuple(_safe(lambda: dev.ao_physical_chans.channel_names, [])),
                do_lines=tuple(_safe(lambda: dev.do_lines.channel_names, [])),
                hwtsp_ai=C.HWTSP in ai_modes, hwtsp_ao=C.HWTSP in ao_modes))
    except Exception as exc:  # noqa: BLE001 - one line with the DAQmx code, as open() reports it
        raise daq_error(exc) from None
    return out


@dataclass(frozen=True)
class CheckRow:
    """One line of the ``hw check`` table: what was checked, what was measured, against what."""

    check: str
    status: CheckStatus
    measured: str
    limit: str


@dataclass(frozen=True)
class HwCheckResult:
    """The ``hw check`` table of one rig."""

    rig: str
    device: str
    duration_s: float
    rows: tuple[CheckRow, ...] = field(default_factory=tuple)

    @property
    def passed(self) -> bool:
        """No row failed."""
        return all(r.status != "fail" for r in self.rows)

    def to_dict(self) -> dict[str, Any]:
        """JSON form (``hw check --json``)."""
        return {"rig": self.rig, "device": self.device, "duration_s": self.duration_s, "passed": self.passed,
                "rows": [asdict(r) for r in self.rows]}


@dataclass(frozen=True)
class CheckLimits:
    """What ``hw check`` accepts, as fractions of each sensor's range.

    Attributes
    ----------
    offset_frac
        |mean - rig file offset| over the range: the zero moved (re-zero the conditioner or
        the LK-H022, or update ``offset_V``).
    noise_frac
        RMS noise over the range (a loose wire, a ground loop, the wrong terminal config).
    rail_frac
        A reading beyond this fraction of the AI range is at the rail.
    loopback_V
        AO read back on an AI: largest difference from the safe voltage, V.
    """

    offset_frac: float = 0.05
    noise_frac: float = 0.01
    rail_frac: float = 0.98
    loopback_V: float = 0.02


def _row(check: str, ok: bool, measured: str, limit: str) -> CheckRow:
    return CheckRow(check, "pass" if ok else "fail", measured, limit)


def _stats(xs: Any) -> tuple[float, float, float]:
    """Mean, RMS deviation and largest |value| of a float array."""
    import numpy as np

    return float(np.mean(xs)), float(np.std(xs)), float(np.max(np.abs(xs)))


def hw_check(rig: RigConfig, *, duration_s: float = 1.0, period_ns: int = 100_000, loopback_ai: str | None = None,
             limits: CheckLimits = CheckLimits(), clock_ns: Callable[[], int] | None = None,
             sleep: Callable[[float], None] = time.sleep,
             progress: Callable[[int, int], None] | None = None) -> HwCheckResult:
    """Hold the safe output, read both sensors for ``duration_s`` and check the rig (see the module doc).

    Parameters
    ----------
    rig
        A ``nidaq`` rig.
    duration_s
        Reading time, s.
    period_ns
        Loop period, ns (the run's rate).
    loopback_ai
        AI channel wired to the AO (amplifier disconnected) for the read-back check; None skips it.
    limits
        Acceptance limits.
    clock_ns, sleep
        Host clock (ns) and sleep (s), injected by tests.
    progress
        Called with (ticks done, ticks total) now and then.

    Raises
    ------
    HardwareError
        The rig cannot be opened (driver, device, a refused setting).
    """
    import numpy as np

    n = max(1, round(duration_s * 1e9 / period_ns))
    be = NidaqBackend(rig, period_ns=period_ns, clock_ns=clock_ns)
    force = np.empty(n)
    pos = np.empty(n)
    alarms = 0
    bad = 0
    watchdog: bool | None = None
    be.open()
    try:
        be.activate()
        ain = AnalogIn()
        for k in range(n):
            if be.wait_sample() is not Status.OK or be.read(k * period_ns, ain) is not Status.OK \
                    or be.write(be.safe_V) is not Status.OK:
                bad += 1
            force[k], pos[k] = ain.force_V, ain.position_V
            alarms += int(ain.position_alarm)
            if progress is not None and (k % 1000 == 0 or k == n - 1):
                progress(k + 1, n)
        if rig.nidaq.failsafe is not None:
            watchdog = be.expire_watchdog(sleep)
    finally:
        be.close()
    rows = _sensor_rows(rig, force, pos, limits)
    rows += _timing_rows(be, n, bad, alarms)
    rows += _line_rows(rig, be, watchdog, n)
    if loopback_ai is not None:
        rows.append(_loopback(rig, be, loopback_ai, limits))
    else:
        rows.append(CheckRow("AO loopback", "skip", "not asked", "--loopback AI (AO wired to it, amplifier off)"))
    return HwCheckResult(rig=rig.name, device=rig.channels.device, duration_s=n * period_ns * 1e-9, rows=tuple(rows))


def _sensor_rows(rig: RigConfig, force: Any, pos: Any, lim: CheckLimits) -> list[CheckRow]:
    """Offsets, noise, rail and range of the AE081 and the LK-H022 (in µN / µm and V)."""
    import numpy as np

    ch = rig.channels
    fs, ps = rig.force_sensor, rig.position_sensor
    rows = []
    for name, xs, offset_V, per_V, rng, unit in (("force (AE081)", force, fs.offset_V, fs.uN_per_V, fs.range_uN, "µN"),
                                                 ("position (LK-H022)", pos, ps.offset_V, ps.um_per_V, ps.range_um,
                                                  "µm")):
        finite = bool(np.isfinite(xs).all())
        mean, rms, peak = _stats(xs) if finite else (math.nan, math.nan, math.nan)
        off = abs(mean - offset_V) * per_V
        rows.append(_row(f"{name} offset", finite and off <= lim.offset_frac * rng,
                         f"{mean:+.4f} V ({off:.3g} {unit} from offset_V)", f"≤ {lim.offset_frac * rng:.3g} {unit}"))
        rows.append(_row(f"{name} noise", finite and rms * per_V <= lim.noise_frac * rng,
                         f"{rms * 1e3:.3g} mV RMS ({rms * per_V:.3g} {unit})", f"≤ {lim.noise_frac * rng:.3g} {unit}"))
        rows.append(_row(f"{name} not at the rail", finite and peak < lim.rail_frac * ch.ai_range_V,
                         f"|V| ≤ {peak:.4f} V", f"< {lim.rail_frac * ch.ai_range_V:.3g} V"))
        span = rng / per_V + abs(offset_V)
        rows.append(_row(f"{name} range fits the AI range", span <= ch.ai_range_V,
                         f"±{rng:g} {unit} = ±{span:.3g} V", f"≤ ±{ch.ai_range_V:g} V (channels.ai_range_V)"))
    return rows


def _timing_rows(be: NidaqBackend, n: int, bad: int, alarms: int) -> list[CheckRow]:
    rows = [_row("sample clock rate", be.accepted_rate_hz == be.rate_hz, f"{be.accepted_rate_hz:g} Hz",
                 f"{be.rate_hz:g} Hz"),
            _row("missed clocks", be.missed_clocks_total == 0, f"{be.missed_clocks_total} in {n} ticks", "0"),
            _row("DAQmx errors in the ticks", bad == 0 and be.errors == 0, f"{max(bad, be.errors)}", "0"),
            CheckRow("AI convert rate", "pass", f"{be.conv_rate_hz / 1e3:g} kHz", "the device's maximum")]
    if be.channels["position_alarm"]:
        rows.append(_row("LK-H022 alarm line", alarms == 0, f"{alarms} of {n} ticks set", "0 (head in range)"))
    else:
        rows.append(CheckRow("LK-H022 alarm line", "skip", "not wired", "channels.position_invalid_di"))
    return rows


def _line_rows(rig: RigConfig, be: NidaqBackend, watchdog: bool | None, n: int) -> list[CheckRow]:
    fs, hb = rig.nidaq.failsafe, rig.nidaq.heartbeat
    if fs is None:
        rows = [CheckRow("fail-safe line + DAQmx watchdog", "fail", "not configured",
                         "[nidaq.failsafe] before a piezo is connected")]
    else:
        rows = [_row("DAQmx watchdog expires and inhibits", bool(watchdog),
                     "expired, line driven to inhibit" if watchdog else "did not expire",
                     f"expires {fs.watchdog_timeout_s * 1e3:g} ms after the last reset")]
        if watchdog and be.watchdog_cleared:
            rows.append(CheckRow("old watchdog expiration", "pass", "found and cleared at open", "-"))
    if hb is None:
        rows.append(CheckRow("heartbeat line", "fail", "not configured",
                             "[nidaq.heartbeat] into the external monostable (docs/realtime.md)"))
    else:
        rows.append(_row("heartbeat line toggles every tick", be.heartbeat_toggles >= n,
                         f"{be.heartbeat_toggles} toggles in {n} ticks",
                         f"every tick; the monostable drops after {hb.timeout_s * 1e3:g} ms (check it on the scope)"))
    return rows


def _loopback(rig: RigConfig, be: NidaqBackend, loopback_ai: str, lim: CheckLimits) -> CheckRow:
    """Read the AO (held at the safe voltage by close's backstop) on ``loopback_ai``, on demand."""
    import numpy as np

    nidaqmx = import_nidaqmx()
    phys = channel_path(rig.channels.device, loopback_ai)
    try:
        with nidaqmx.Task("puncture-rt-loopback") as task:
            task.ai_channels.add_ai_voltage_chan(phys, min_val=-rig.channels.ao_range_V,
                                                 max_val=rig.channels.ao_range_V)
            reader = importlib.import_module("nidaqmx.stream_readers").AnalogMultiChannelReader(task.in_stream)
            reader.verify_array_shape = False  # one channel, one sample: no attribute query per call
            buf = np.zeros(1)
            vals = []
            for _ in range(100):  # on demand, one sample a call (DAQmxReadAnalogF64, as the loop reads)
                reader.read_one_sample(buf, timeout=1.0)
                vals.append(float(buf[0]))
            v = float(np.mean(vals))
    except Exception as exc:  # noqa: BLE001 - a row, not a crash: the table is the answer
        return CheckRow("AO loopback", "fail", f"read failed: {str(exc).strip().splitlines()[0]}", phys)
    return _row("AO loopback", abs(v - be.safe_V) <= lim.loopback_V, f"{v:+.4f} V on {phys}",
                f"{be.safe_V:+.4f} V ± {lim.loopback_V * 1e3:g} mV (the safe voltage)")

"""Device drivers: volts ↔ physical units, the same classes for the sim and a real DAQ.

* :class:`ForceSensorDriver`: AE081 (AE801) force sensor + conditioner, V ↔ µN, tare.
* :class:`PositionSensorDriver`: Keyence LK-H022 analog output, V ↔ µm, validity.
* :class:`AmplifierDriver`: piezo amplifier, piezo V ↔ DAQ V, output clamp.

The per-cycle methods take and return Python floats, never raise and allocate nothing.
The reverse conversions (physical → volts) are what the simulated DAQ uses to produce
sensor voltages, so a calibration error shows up the same way in sim and on hardware.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from puncture_rt.config.rig import Amplifier, ForceSensor, PositionSensor

#: Half-width of the window around ``invalid_V`` that marks an LK-H022 reading invalid, V.
INVALID_WINDOW_V: float = 0.05


class ForceSensorDriver:
    """AE081 force sensor: ``f = (V − offset_V)·uN_per_V − tare_uN``.

    Parameters
    ----------
    cfg
        Calibration from the rig file.

    Attributes
    ----------
    tare_uN
        Force subtracted from every reading, µN (set by :meth:`tare`).
    """

    __slots__ = ("cfg", "_k", "_off", "_range", "tare_uN")

    def __init__(self, cfg: ForceSensor) -> None:
        self.cfg = cfg
        self._k = float(cfg.uN_per_V)
        self._off = float(cfg.offset_V)
        self._range = float(cfg.range_uN)
        self.tare_uN = 0.0

    def to_uN(self, volts: float) -> float:
        """Conditioner output, V → tared force, µN (NaN stays NaN)."""
        return (volts - self._off) * self._k - self.tare_uN

    def to_V(self, f_uN: float) -> float:
        """Physical force, µN → conditioner output, V (no tare: the sensor does not know it)."""
        return self._off + f_uN / self._k

    def in_range(self, f_uN: float) -> bool:
        """True when ``|f_uN| ≤ range_uN``; NaN is out of range."""
        return -self._range <= f_uN <= self._range

    def tare(self, current_uN: float) -> None:
        """Shift the zero so that the present reading ``current_uN`` (µN, tared as now) reads 0.

        A non-finite value is ignored.
        """
        if math.isfinite(current_uN):
            self.tare_uN += current_uN

    def tare_from(self, samples_uN: Iterable[float]) -> bool:
        """Tare on the mean of ``samples_uN`` (readings from :meth:`to_uN`), µN.

        Non-finite samples are skipped. Returns False (and keeps the tare) when no
        sample is finite.
        """
        total = 0.0
        count = 0
        for s in samples_uN:
            if math.isfinite(s):
                total += s
                count += 1
        if count == 0:
            return False
        self.tare(total / count)
        return True

    def reset_tare(self) -> None:
        """Forget the tare."""
        self.tare_uN = 0.0


class PositionSensorDriver:
    """LK-H022 analog output: ``x = (V − offset_V)·um_per_V``.

    Parameters
    ----------
    cfg
        Calibration from the rig file.
    """

    __slots__ = ("cfg", "_k", "_off", "_range", "_inv")

    def __init__(self, cfg: PositionSensor) -> None:
        self.cfg = cfg
        self._k = float(cfg.um_per_V)
        self._off = float(cfg.offset_V)
        self._range = float(cfg.range_um)
        self._inv = float(cfg.invalid_V)

    def to_um(self, volts: float) -> float:
        """Analog output, V → position, µm (NaN stays NaN)."""
        return (volts - self._off) * self._k

    def to_V(self, x_um: float) -> float:
        """Position, µm → analog output, V."""
        return self._off + x_um / self._k

    @property
    def invalid_V(self) -> float:
        """Voltage the head drives when its reading is invalid, V."""
        return self._inv

    def valid(self, volts: float, alarm: bool = False) -> bool:
        """Whether a sample is a usable position.

        Invalid when the alarm line is set, the voltage is NaN, it lies within
        ±0.05 V of ``invalid_V``, or the converted position exceeds ``±range_um``.
        """
        if alarm or volts != volts:
            return False
        if abs(volts - self._inv) < INVALID_WINDOW_V:
            return False
        return abs((volts - self._off) * self._k) <= self._range


class AmplifierDriver:
    """Piezo amplifier: piezo volts = gain · DAQ volts.

    Parameters
    ----------
    cfg
        Amplifier from the rig file.
    ao_range_V
        DAQ analog-output range ±, V.

    Attributes
    ----------
    lo_V, hi_V
        Commandable piezo-voltage interval, V: the amplifier's output range
        intersected with ``±ao_range_V·gain``.
    """

    __slots__ = ("cfg", "_g", "_inv_g", "lo_V", "hi_V", "_safe_V")

    def __init__(self, cfg: Amplifier, ao_range_V: float) -> None:
        self.cfg = cfg
        self._g = float(cfg.gain)
        self._inv_g = 1.0 / self._g
        lo, hi = cfg.commandable_V(float(ao_range_V))
        self.lo_V = float(lo)
        self.hi_V = float(hi)
        self._safe_V = min(self.hi_V, max(self.lo_V, 0.0))

    def clamp(self, u_V: float) -> float:
        """Piezo command, V → the nearest commandable value, V.

        NaN maps to 0 V clamped into the interval (the safe output), never NaN.
        """
        if u_V != u_V:
            return self._safe_V
        if u_V > self.hi_V:
            return self.hi_V
        if u_V < self.lo_V:
            return self.lo_V
        return u_V

    def to_daq_V(self, u_V: float) -> float:
        """Piezo volts → DAQ output volts (no clamping)."""
        return u_V * self._inv_g

    def from_daq_V(self, v: float) -> float:
        """DAQ output volts → piezo volts (no clamping)."""
        return v * self._g

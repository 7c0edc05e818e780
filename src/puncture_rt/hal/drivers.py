"""Device drivers: volts ↔ physical units, the same classes for the sim and a real DAQ.

* :class:`ForceSensorDriver`: AE081 (AE801) force sensor + conditioner, V ↔ µN, tare.
* :class:`PositionSensorDriver`: Keyence LK-H022 analog output, V ↔ µm, validity.
* :class:`AmplifierDriver`: piezo amplifier, piezo V ↔ DAQ V, output clamp.

The per-cycle methods take and return Python floats, never raise and allocate nothing.
Each conversion is a kernel (:mod:`puncture_rt.core.compile.jit`) over a calibration block at offset
``o`` of a flat parameter container (indices ``FD_*``, ``PD_*``, ``AD_*``); the driver
classes hold ``(params, offset)`` (their own container, or a block of the rig's
:attr:`~puncture_rt.hal.rig.Rig.params`) and call the kernels, so the simulated DAQ,
the rig and the compiled loop share one source for every conversion.
The reverse conversions (physical → volts) are what the simulated DAQ uses to produce
sensor voltages, so a calibration error shows up the same way in sim and on hardware.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from puncture_rt.core.compile import jit
from puncture_rt.config.rig import Amplifier, ForceSensor, PositionSensor
from puncture_rt.core.compile.jit import FloatBuf, njit

#: Half-width of the window around ``invalid_V`` that marks an LK-H022 reading invalid, V.
INVALID_WINDOW_V: float = 0.05

# force-sensor calibration block
FD_K = 0        # µN/V
FD_OFF = 1      # V
FD_RANGE = 2    # µN
FD_TARE = 3     # µN
FD_SIZE = 4
# position-sensor calibration block
PD_K = 0        # µm/V
PD_OFF = 1      # V
PD_RANGE = 2    # µm
PD_INV = 3      # V
PD_SIZE = 4
# amplifier block
AD_G = 0        # V/V
AD_INV_G = 1
AD_LO = 2       # commandable piezo V
AD_HI = 3
AD_SAFE = 4     # what NaN maps to, V
AD_SIZE = 5


@njit
def force_to_uN(pr: FloatBuf, o: int, volts: float) -> float:
    """Conditioner output, V → tared force ``(V − offset_V)·uN_per_V − tare_uN``, µN (NaN stays NaN)."""
    return (volts - pr[o + FD_OFF]) * pr[o + FD_K] - pr[o + FD_TARE]


@njit
def force_to_V(pr: FloatBuf, o: int, f_uN: float) -> float:
    """Physical force, µN → conditioner output ``offset_V + f/uN_per_V``, V (no tare)."""
    return pr[o + FD_OFF] + f_uN / pr[o + FD_K]


@njit
def force_in_range(pr: FloatBuf, o: int, f_uN: float) -> bool:
    """True when ``|f_uN| ≤ range_uN``; NaN is out of range."""
    r = pr[o + FD_RANGE]
    return -r <= f_uN <= r


@njit
def position_to_um(pr: FloatBuf, o: int, volts: float) -> float:
    """Analog output, V → position ``(V − offset_V)·um_per_V``, µm (NaN stays NaN)."""
    return (volts - pr[o + PD_OFF]) * pr[o + PD_K]


@njit
def position_to_V(pr: FloatBuf, o: int, x_um: float) -> float:
    """Position, µm → analog output ``offset_V + x/um_per_V``, V."""
    return pr[o + PD_OFF] + x_um / pr[o + PD_K]


@njit
def position_valid(pr: FloatBuf, o: int, volts: float, alarm: bool) -> bool:
    """LK-H022 validity: no alarm, not NaN, not within ±0.05 V of ``invalid_V``, ``|x| ≤ range_um``."""
    if alarm or volts != volts:
        return False
    if abs(volts - pr[o + PD_INV]) < INVALID_WINDOW_V:
        return False
    return abs(position_to_um(pr, o, volts)) <= pr[o + PD_RANGE]


@njit
def amp_clamp(pr: FloatBuf, o: int, u_V: float) -> float:
    """Piezo command, V → the nearest commandable value, V (NaN → the safe output)."""
    if u_V != u_V:
        return pr[o + AD_SAFE]
    if u_V > pr[o + AD_HI]:
        return pr[o + AD_HI]
    if u_V < pr[o + AD_LO]:
        return pr[o + AD_LO]
    return u_V


@njit
def amp_to_daq_V(pr: FloatBuf, o: int, u_V: float) -> float:
    """Piezo volts → DAQ output volts ``u/gain`` (no clamping)."""
    return u_V * pr[o + AD_INV_G]


@njit
def amp_from_daq_V(pr: FloatBuf, o: int, v: float) -> float:
    """DAQ output volts → piezo volts ``gain·v`` (no clamping)."""
    return v * pr[o + AD_G]


def _block(pr: FloatBuf | None, o: int, size: int) -> tuple[FloatBuf, int]:
    return (jit.zeros(size), 0) if pr is None else (pr, int(o))


class ForceSensorDriver:
    """AE081 force sensor: ``f = (V − offset_V)·uN_per_V − tare_uN``.

    Parameters
    ----------
    cfg
        Calibration from the rig file.
    pr, o
        Parameter container and offset of this driver's ``FD_*`` block (None: its own).

    Attributes
    ----------
    tare_uN
        Force subtracted from every reading, µN (set by :meth:`tare`; kept in ``pr``).
    """

    __slots__ = ("cfg", "pr", "o")

    def __init__(self, cfg: ForceSensor, pr: FloatBuf | None = None, o: int = 0) -> None:
        self.cfg = cfg
        self.pr, self.o = _block(pr, o, FD_SIZE)
        self.pr[self.o + FD_K] = float(cfg.uN_per_V)
        self.pr[self.o + FD_OFF] = float(cfg.offset_V)
        self.pr[self.o + FD_RANGE] = float(cfg.range_uN)
        self.pr[self.o + FD_TARE] = 0.0

    @property
    def uN_per_V(self) -> float:
        """Sensitivity, µN/V."""
        return float(self.pr[self.o + FD_K])

    @property
    def tare_uN(self) -> float:
        """Force subtracted from every reading, µN."""
        return float(self.pr[self.o + FD_TARE])

    def to_uN(self, volts: float) -> float:
        """Conditioner output, V → tared force, µN (NaN stays NaN)."""
        return float(force_to_uN(self.pr, self.o, volts))

    def to_V(self, f_uN: float) -> float:
        """Physical force, µN → conditioner output, V (no tare: the sensor does not know it)."""
        return float(force_to_V(self.pr, self.o, f_uN))

    def in_range(self, f_uN: float) -> bool:
        """True when ``|f_uN| ≤ range_uN``; NaN is out of range."""
        return bool(force_in_range(self.pr, self.o, f_uN))

    def tare(self, current_uN: float) -> None:
        """Shift the zero so that the present reading ``current_uN`` (µN, tared as now) reads 0.

        A non-finite value is ignored.
        """
        if math.isfinite(current_uN):
            self.pr[self.o + FD_TARE] = self.tare_uN + current_uN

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
        self.pr[self.o + FD_TARE] = 0.0


class PositionSensorDriver:
    """LK-H022 analog output: ``x = (V − offset_V)·um_per_V``.

    Parameters
    ----------
    cfg
        Calibration from the rig file.
    pr, o
        Parameter container and offset of this driver's ``PD_*`` block (None: its own).
    """

    __slots__ = ("cfg", "pr", "o")

    def __init__(self, cfg: PositionSensor, pr: FloatBuf | None = None, o: int = 0) -> None:
        self.cfg = cfg
        self.pr, self.o = _block(pr, o, PD_SIZE)
        self.pr[self.o + PD_K] = float(cfg.um_per_V)
        self.pr[self.o + PD_OFF] = float(cfg.offset_V)
        self.pr[self.o + PD_RANGE] = float(cfg.range_um)
        self.pr[self.o + PD_INV] = float(cfg.invalid_V)

    def to_um(self, volts: float) -> float:
        """Analog output, V → position, µm (NaN stays NaN)."""
        return float(position_to_um(self.pr, self.o, volts))

    def to_V(self, x_um: float) -> float:
        """Position, µm → analog output, V."""
        return float(position_to_V(self.pr, self.o, x_um))

    @property
    def invalid_V(self) -> float:
        """Voltage the head drives when its reading is invalid, V."""
        return float(self.pr[self.o + PD_INV])

    def valid(self, volts: float, alarm: bool = False) -> bool:
        """Whether a sample is a usable position.

        Invalid when the alarm line is set, the voltage is NaN, it lies within
        ±0.05 V of ``invalid_V``, or the converted position exceeds ``±range_um``.
        """
        return bool(position_valid(self.pr, self.o, volts, bool(alarm)))


class AmplifierDriver:
    """Piezo amplifier: piezo volts = gain · DAQ volts.

    Parameters
    ----------
    cfg
        Amplifier from the rig file.
    ao_range_V
        DAQ analog-output range ±, V.
    pr, o
        Parameter container and offset of this driver's ``AD_*`` block (None: its own).

    Attributes
    ----------
    lo_V, hi_V
        Commandable piezo-voltage interval, V: the amplifier's output range
        intersected with ``±ao_range_V·gain``.
    """

    __slots__ = ("cfg", "pr", "o")

    def __init__(self, cfg: Amplifier, ao_range_V: float, pr: FloatBuf | None = None, o: int = 0) -> None:
        self.cfg = cfg
        self.pr, self.o = _block(pr, o, AD_SIZE)
        g = float(cfg.gain)
        lo, hi = cfg.commandable_V(float(ao_range_V))
        lo, hi = float(lo), float(hi)
        self.pr[self.o + AD_G] = g
        self.pr[self.o + AD_INV_G] = 1.0 / g
        self.pr[self.o + AD_LO] = lo
        self.pr[self.o + AD_HI] = hi
        self.pr[self.o + AD_SAFE] = min(hi, max(lo, 0.0))

    @property
    def lo_V(self) -> float:
        """Lowest commandable piezo voltage, V."""
        return float(self.pr[self.o + AD_LO])

    @property
    def hi_V(self) -> float:
        """Highest commandable piezo voltage, V."""
        return float(self.pr[self.o + AD_HI])

    def clamp(self, u_V: float) -> float:
        """Piezo command, V → the nearest commandable value, V.

        NaN maps to 0 V clamped into the interval (the safe output), never NaN.
        """
        return float(amp_clamp(self.pr, self.o, u_V))

    def to_daq_V(self, u_V: float) -> float:
        """Piezo volts → DAQ output volts (no clamping)."""
        return float(amp_to_daq_V(self.pr, self.o, u_V))

    def from_daq_V(self, v: float) -> float:
        """DAQ output volts → piezo volts (no clamping)."""
        return float(amp_from_daq_V(self.pr, self.o, v))

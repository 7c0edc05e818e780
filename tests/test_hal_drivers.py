"""Device drivers: hand-computed conversions, validity flags, tare and the amplifier clamp."""

from __future__ import annotations

import math

import pytest

from puncture_rt.config.rig import Amplifier, ForceSensor, PositionSensor
from puncture_rt.hal.drivers import AmplifierDriver, ForceSensorDriver, PositionSensorDriver


# ---------------------------------------------------------------------- AE081
def test_force_volts_to_uN() -> None:
    d = ForceSensorDriver(ForceSensor(uN_per_V=200.0, offset_V=0.5, range_uN=2000.0))
    assert d.to_uN(0.5) == 0.0
    assert d.to_uN(3.0) == pytest.approx(500.0)     # (3.0 − 0.5)·200
    assert d.to_uN(-1.5) == pytest.approx(-400.0)   # (−1.5 − 0.5)·200
    assert math.isnan(d.to_uN(math.nan))
    assert d.to_V(500.0) == pytest.approx(3.0)
    for v in (-3.0, 0.1, 7.7):
        assert d.to_V(d.to_uN(v)) == pytest.approx(v)


def test_force_range() -> None:
    d = ForceSensorDriver(ForceSensor(range_uN=2000.0))
    assert d.in_range(0.0) and d.in_range(2000.0) and d.in_range(-1999.9)
    assert not d.in_range(2000.1) and not d.in_range(-2500.0)
    assert not d.in_range(math.nan) and not d.in_range(math.inf)


def test_force_tare() -> None:
    d = ForceSensorDriver(ForceSensor(uN_per_V=200.0))
    assert d.to_uN(0.06) == pytest.approx(12.0)
    d.tare(d.to_uN(0.06))
    assert d.tare_uN == pytest.approx(12.0)
    assert d.to_uN(0.06) == pytest.approx(0.0)
    assert d.to_uN(1.06) == pytest.approx(200.0)
    # a second tare is relative to the tared reading
    assert d.tare_from([d.to_uN(0.07), d.to_uN(0.09), math.nan])  # 2 µN and 6 µN: mean 4 µN
    assert d.tare_uN == pytest.approx(16.0)
    assert not d.tare_from([math.nan, math.inf])
    assert d.tare_uN == pytest.approx(16.0)
    d.tare(math.nan)
    assert d.tare_uN == pytest.approx(16.0)
    d.reset_tare()
    assert d.tare_uN == 0.0


# ---------------------------------------------------------------------- LK-H022
def test_position_volts_to_um_and_validity() -> None:
    d = PositionSensorDriver(PositionSensor(um_per_V=25.0, offset_V=-0.2, range_um=240.0, invalid_V=10.8))
    assert d.to_um(-0.2) == 0.0
    assert d.to_um(2.0) == pytest.approx(55.0)     # (2.0 + 0.2)·25
    assert d.to_V(55.0) == pytest.approx(2.0)
    assert d.valid(2.0)
    assert not d.valid(2.0, alarm=True)
    assert not d.valid(math.nan)
    assert not d.valid(10.8) and not d.valid(10.76) and not d.valid(10.84)
    assert d.valid(9.3)                             # 237.5 µm: inside ±240 µm
    assert not d.valid(9.6)                         # 245 µm: beyond the range
    assert not d.valid(-9.9)                        # −242.5 µm
    assert d.invalid_V == 10.8


# ---------------------------------------------------------------------- amplifier
def test_amplifier_clamp_and_conversion() -> None:
    d = AmplifierDriver(Amplifier(gain=15.0, out_min_V=-20.0, out_max_V=150.0), ao_range_V=10.0)
    assert (d.lo_V, d.hi_V) == (-20.0, 150.0)
    assert d.clamp(75.0) == 75.0
    assert d.clamp(151.0) == 150.0
    assert d.clamp(-25.0) == -20.0
    assert d.clamp(math.nan) == 0.0
    assert d.clamp(math.inf) == 150.0
    assert d.to_daq_V(75.0) == pytest.approx(5.0)
    assert d.from_daq_V(5.0) == pytest.approx(75.0)


def test_amplifier_clamp_limited_by_ao_range() -> None:
    # ±5 V AO × gain 15 = ±75 V: tighter than the amplifier's −20..150 V on the top
    d = AmplifierDriver(Amplifier(gain=15.0, out_min_V=-20.0, out_max_V=150.0), ao_range_V=5.0)
    assert (d.lo_V, d.hi_V) == (-20.0, 75.0)
    assert d.clamp(100.0) == 75.0
    # amplifier range entirely positive: NaN maps to the nearest safe value
    d2 = AmplifierDriver(Amplifier(gain=10.0, out_min_V=10.0, out_max_V=100.0), ao_range_V=10.0)
    assert d2.clamp(math.nan) == 10.0 and d2.clamp(0.0) == 10.0

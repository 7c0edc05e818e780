"""The Rig (backend + drivers in physical units), its factory and the shipped rig files."""

from __future__ import annotations

import math
import sys
import tomllib
from pathlib import Path

import pytest
from _faulty import FaultyDaq

from puncture_rt.config.rig import Backend, RigConfig
from puncture_rt.config.sim import Embryo, SensorModel, SimPhysics
from puncture_rt.core.errors import HardwareError
from puncture_rt.hal.base import DaqBackend, Measurement, Status
from puncture_rt.hal.rig import Rig, make_rig, open_rig
from puncture_rt.hal.sim import SimDaq

ROOT = Path(__file__).resolve().parents[1]
HAL = ROOT / "hal"
PERIOD_NS = 100_000


# ---------------------------------------------------------------------- rig files
def test_sim_toml_equals_the_defaults() -> None:
    with (HAL / "sim.toml").open("rb") as fh:
        assert RigConfig.model_validate(tomllib.load(fh)) == RigConfig()


@pytest.mark.parametrize("path", sorted(p for p in HAL.glob("sim*.toml")), ids=lambda p: p.name)
def test_every_sim_rig_file_validates(path: Path) -> None:
    with path.open("rb") as fh:
        rig = RigConfig.model_validate(tomllib.load(fh))
    assert rig.backend is Backend.SIM and rig.sim is not None
    r = open_rig(rig, seed=0)
    m = Measurement()
    for k in range(1, 101):
        assert r.read(k * PERIOD_NS, m) is Status.OK
        assert r.write(30.0) is Status.OK
    assert m.x_valid and m.f_valid
    r.close()


def test_shipped_variants() -> None:
    def load(name: str) -> RigConfig:
        with (HAL / name).open("rb") as fh:
            return RigConfig.model_validate(tomllib.load(fh))

    assert isinstance(load("sim-embryo.toml").sim.environment, Embryo)  # type: ignore[union-attr]
    const = load("sim-load-constant.toml").sim
    assert const is not None and const.load.kind.value == "constant" and const.load.mass_kg == 0.022
    inc = load("sim-load-increasing.toml").sim
    assert inc is not None and inc.load.kind.value == "increasing"
    assert (inc.load.start_kg, inc.load.end_kg, inc.load.ramp_s) == (0.005, 0.011, 6.0)
    assert not const.load.gravity_axis and not inc.load.gravity_axis


def test_true_M_against_the_paper() -> None:
    stage = RigConfig().sim.stage  # type: ignore[union-attr]
    M = stage.M_true()
    assert M == pytest.approx(2.533e-6, rel=1e-3)  # 1/(G·ωn²), G = 1 µm/V, 100 Hz (docs/sim.md)
    assert 0.105e-5 / M == pytest.approx(0.4145, abs=1e-3)
    r = make_rig(RigConfig())
    assert isinstance(r.backend, SimDaq)
    assert r.backend.physics.M_true() == pytest.approx(M)


# ---------------------------------------------------------------------- Rig
def _quiet() -> RigConfig:
    sens = dict(bandwidth_hz=1e12, delay_samples=0, noise_rms=0.0)
    return RigConfig(sim=SimPhysics(quantize=False, force_sensor=SensorModel(**sens),  # type: ignore[arg-type]
                                    position_sensor=SensorModel(**sens)))  # type: ignore[arg-type]


def test_read_write_in_physical_units() -> None:
    r = open_rig(_quiet(), seed=0)
    m = Measurement()
    assert r.write(60.0) is Status.OK
    assert r.applied_u_V == 60.0
    for k in range(1, 5001):
        r.read(k * PERIOD_NS, m)
    ph = r.backend.physics  # type: ignore[attr-defined]
    assert m.t_ns == 5000 * PERIOD_NS
    assert m.x_um == pytest.approx(ph.x_um, abs=1e-9)
    assert m.f_uN == pytest.approx(ph.f_contact_uN, abs=1e-9)
    assert m.x_valid and m.f_valid
    assert ph.u_target_V == pytest.approx(60.0)


def test_write_clamps_and_records_the_applied_voltage() -> None:
    r = open_rig(RigConfig(), seed=0)
    assert r.write(400.0) is Status.OK and r.applied_u_V == 150.0
    assert r.backend.last_write_V == pytest.approx(10.0, abs=1e-3)  # type: ignore[attr-defined]
    assert r.write(-90.0) is Status.OK and r.applied_u_V == -20.0
    assert r.write(math.nan) is Status.OK and r.applied_u_V == 0.0
    lsb = 20.0 / 65536
    r.write(33.3)
    assert abs(r.backend.last_write_V * 15.0 - 33.3) <= 0.5 * lsb * 15.0 + 1e-12  # type: ignore[attr-defined]


def test_tare_removes_the_sensor_bias() -> None:
    rig = RigConfig(sim=SimPhysics(force_sensor=SensorModel(bandwidth_hz=5000.0, noise_rms=0.5, bias=12.0)))
    r = open_rig(rig, seed=4)
    m = Measurement()
    r.read(PERIOD_NS, m)
    assert m.f_uN == pytest.approx(12.0, abs=3.0)
    assert r.tare(400) is Status.OK
    assert r.force.tare_uN == pytest.approx(12.0, abs=0.2)
    fs = []
    for k in range(2, 402):
        r.read(k * PERIOD_NS, m)
        fs.append(m.f_uN)
    assert sum(fs) / len(fs) == pytest.approx(0.0, abs=0.2)


def test_read_error_and_invalid_flags() -> None:
    """The rig's own error paths, under a backend that fails (the run's faults are the tick's, blocks.faults)."""
    cfg = RigConfig()
    daq = FaultyDaq(SimDaq(cfg, period_ns=PERIOD_NS, seed=0))
    r = Rig(daq, cfg)
    r.open()
    m = Measurement()
    daq.kind = "read_error"
    assert r.read(PERIOD_NS, m) is Status.ERROR
    assert math.isnan(m.f_uN) and math.isnan(m.x_um) and not m.f_valid and not m.x_valid
    assert r.tare(10) is Status.ERROR
    daq.kind = "position_invalid"
    assert r.read(2 * PERIOD_NS, m) is Status.OK and not m.x_valid and m.f_valid
    daq.kind = "force_nan"
    assert r.read(3 * PERIOD_NS, m) is Status.OK and not m.f_valid and m.x_valid
    daq.kind, daq.value = "force_offset", 5000.0 / cfg.force_sensor.uN_per_V
    assert r.read(4 * PERIOD_NS, m) is Status.OK and not m.f_valid  # 5 mN: beyond the ±2 mN range
    daq.kind = "write_error"
    r.write(10.0)
    applied = r.applied_u_V
    assert r.write(20.0) is Status.ERROR and r.applied_u_V == applied
    daq.kind = None
    assert r.read(5 * PERIOD_NS, m) is Status.OK and m.f_valid and m.x_valid
    assert r.write(20.0) is Status.OK and r.applied_u_V == 20.0


def test_rig_properties_and_context_manager() -> None:
    with make_rig(RigConfig(), seed=1) as r:
        assert isinstance(r, Rig)
        assert r.hardware_paced is False
        assert r.wait_sample() is Status.OK
    r.close()  # twice is fine


def test_nidaq_missing_raises_hardware_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "puncture_rt.hal.nidaq", None)  # makes the import fail
    with pytest.raises(HardwareError, match="nidaq"):
        make_rig(RigConfig(backend=Backend.NIDAQ, sim=None))


def test_many_ticks_of_the_real_read_write_path() -> None:
    """The per-cycle path a run takes (read, write, read back), over many ticks.

    Its cost is measured by scripts/bench_sim.py and bench_loop.py, not here: the
    machines are shared and a timing bound only flakes.
    """
    r = open_rig(RigConfig(), seed=0)
    m = Measurement()
    try:
        assert r.activate(0.0) is Status.OK and r.applied_u_V == 0.0
        for k in range(1, 20_001):
            u = 50.0 + 20.0 * math.sin(k * 1e-3)
            assert r.read(k * PERIOD_NS, m) is Status.OK
            assert m.f_valid and m.x_valid and math.isfinite(m.f_uN) and math.isfinite(m.x_um)
            assert r.write(u) is Status.OK and r.applied_u_V == u
        assert r.backend.t_ns == 20_000 * PERIOD_NS  # type: ignore[attr-defined]
        assert m.x_um > 1.0                          # the stage moved under the written voltage
        assert r.deactivate(0.0) is Status.OK and r.applied_u_V == 0.0
    finally:
        r.close()


class _HookDaq:
    """A backend that logs the lifecycle calls."""

    hardware_paced = False

    def __init__(self, fail: str = "") -> None:
        self.calls: list[str] = []
        self.fail = fail

    def open(self) -> None: ...
    def close(self) -> None: ...
    def read(self, t_ns: int, out) -> Status:  # type: ignore[no-untyped-def]
        return Status.OK

    def write(self, volts: float) -> Status:
        self.calls.append(f"write {volts:g}")
        return Status.ERROR if self.fail == "write" else Status.OK

    def activate(self) -> Status:
        self.calls.append("activate")
        return Status.ERROR if self.fail == "activate" else Status.OK

    def deactivate(self) -> Status:
        self.calls.append("deactivate")
        return Status.OK

    def wait_sample(self) -> Status:
        return Status.OK


@pytest.mark.parametrize("fail", ["", "write", "activate"])
def test_rig_lifecycle_hooks_start_and_leave_the_output_safe(fail: str) -> None:
    daq = _HookDaq(fail)
    rig = Rig(daq, RigConfig())  # type: ignore[arg-type]
    expect = Status.ERROR if fail else Status.OK
    assert rig.activate(0.0) is expect
    assert rig.deactivate(0.0) is (Status.ERROR if fail == "write" else Status.OK)
    # the backend starts before the safe output is written, and stops after it is written again
    assert daq.calls == ["activate", "write 0", "write 0", "deactivate"]


class _RailDaq(DaqBackend):
    """A backend that returns fixed volts, to drive the rig's saturation check."""

    def __init__(self, force_V: float, position_V: float) -> None:
        self.force_V, self.position_V = force_V, position_V

    def open(self) -> None: ...
    def close(self) -> None: ...

    def read(self, t_ns: int, out) -> Status:  # type: ignore[no-untyped-def]
        out.force_V, out.position_V, out.position_alarm, out.t_ns = self.force_V, self.position_V, False, t_ns
        return Status.OK

    def write(self, volts: float) -> Status:
        return Status.OK

    def wait_sample(self) -> Status:
        return Status.OK


@pytest.mark.parametrize("force_V,position_V,f_ok,x_ok", [
    (9.0, 1.0, True, True),
    (9.99969, 1.0, False, True),       # the ±10 V converter's top code: saturated, value unknown
    (-10.0, 1.0, False, True),
    (1.0, 9.99969, True, False),       # position at the rail
    (1.0, -10.0, True, False),
])
def test_saturated_inputs_are_not_valid(force_V: float, position_V: float, f_ok: bool, x_ok: bool) -> None:
    # with a 2.2 mN sensor range the rail (2.0 mN at 10 V) is inside the range: only saturation can flag it
    cfg = RigConfig.model_validate({"force_sensor": {"range_uN": 2200.0}, "position_sensor": {"range_um": 300.0}})
    rig = Rig(_RailDaq(force_V, position_V), cfg)
    m = Measurement()
    assert rig.read(0, m) is Status.OK
    assert (m.f_valid, m.x_valid) == (f_ok, x_ok)

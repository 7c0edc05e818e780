"""NI-DAQmx backend without hardware: channel map, error paths, task setup with a fake nidaqmx.

Nothing here has run on NI hardware; the one hardware test is skipped without a device.
"""

from __future__ import annotations

import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from puncture_rt.config.loading import load_rig
from puncture_rt.errors import HardwareError
from puncture_rt.hal.base import AnalogIn, Status
from puncture_rt.hal.nidaq import NidaqBackend, channel_map, channel_path
from puncture_rt.hal.rig import make_rig

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "hal" / "nidaq-example.toml"


def test_channel_path() -> None:
    assert channel_path("Dev1", "ai0") == "Dev1/ai0"
    assert channel_path("Dev1", " ao0 ") == "Dev1/ao0"
    assert channel_path("Dev1", "port0/line0") == "Dev1/port0/line0"
    assert channel_path("Dev1", "Dev2/ai3") == "Dev2/ai3"
    assert channel_path("Dev1", "cDAQ1Mod1/ai0") == "cDAQ1Mod1/ai0"
    with pytest.raises(HardwareError):
        channel_path("Dev1", "  ")


def test_example_rig_channel_map() -> None:
    rig = load_rig(EXAMPLE)
    assert rig.backend.value == "nidaq"
    assert channel_map(rig) == {"force": "Dev1/ai0", "position": "Dev1/ai1", "command": "Dev1/ao0",
                                "position_alarm": "Dev1/port0/line0", "sample_clock": "/Dev1/ai/SampleClock"}


def _no_nidaqmx(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # import fails as if not installed


def test_missing_package_is_one_hardware_error(monkeypatch: pytest.MonkeyPatch) -> None:
    _no_nidaqmx(monkeypatch)
    rig = make_rig(load_rig(EXAMPLE), period_ns=100_000)
    assert rig.hardware_paced
    with pytest.raises(HardwareError) as err:
        rig.open()
    assert "nidaqmx" in str(err.value) and "\n" not in str(err.value)
    assert err.value.exit_code == 3


# ---------------------------------------------------------------- fake nidaqmx
class _FakeDaqError(Exception):
    pass


class _FakeNotFound(_FakeDaqError):
    pass


def _fake_nidaqmx(devices: list[str], *, fail: Exception | None = None) -> dict[str, types.ModuleType]:
    log: list[tuple[object, ...]] = []

    class _Chans:
        def __init__(self, kind: str) -> None:
            self.kind = kind

        def add_ai_voltage_chan(self, name: str, **kw: object) -> None:
            log.append(("ai", name, kw["min_val"], kw["max_val"], kw["terminal_config"]))

        def add_ao_voltage_chan(self, name: str, **kw: object) -> None:
            log.append(("ao", name, kw["min_val"], kw["max_val"]))

        def add_di_chan(self, name: str, **kw: object) -> None:
            log.append(("di", name))

    class _Timing:
        def cfg_samp_clk_timing(self, rate: float, **kw: object) -> None:
            log.append(("timing", rate, kw.get("sample_mode"), kw.get("source")))

    class Task:
        def __init__(self, name: str = "") -> None:
            if fail is not None:
                raise fail
            self.name = name
            self.ai_channels = self.ao_channels = self.di_channels = _Chans(name)
            self.timing = _Timing()
            self.in_stream = self.out_stream = object()
            self.late = [False, True, False]

        def start(self) -> None:
            log.append(("start", self.name))

        def close(self) -> None:
            log.append(("close", self.name))

        def wait_for_next_sample_clock(self, timeout: float = 10.0) -> bool:
            return self.late.pop(0) if self.late else False

        def read(self) -> bool:
            return False

    class AnalogMultiChannelReader:
        def __init__(self, stream: object) -> None:
            pass

        def read_one_sample(self, buf: np.ndarray, timeout: float = 10.0) -> None:
            buf[0] = 1.5
            buf[1] = -2.0

    class AnalogSingleChannelWriter:
        def __init__(self, stream: object) -> None:
            pass

        def write_one_sample(self, value: float, timeout: float = 10.0) -> None:
            log.append(("write", value))

    root = types.ModuleType("nidaqmx")
    root.Task = Task  # type: ignore[attr-defined]
    root.log = log  # type: ignore[attr-defined]
    system = types.ModuleType("nidaqmx.system")
    dev = [types.SimpleNamespace(name=d) for d in devices]
    system.System = types.SimpleNamespace(local=lambda: types.SimpleNamespace(devices=dev))  # type: ignore[attr-defined]
    root.system = system  # type: ignore[attr-defined]
    errors = types.ModuleType("nidaqmx.errors")
    errors.DaqError = _FakeDaqError  # type: ignore[attr-defined]
    errors.DaqNotFoundError = _FakeNotFound  # type: ignore[attr-defined]
    constants = types.ModuleType("nidaqmx.constants")
    constants.AcquisitionType = types.SimpleNamespace(HW_TIMED_SINGLE_POINT="HWTSP")  # type: ignore[attr-defined]
    constants.TerminalConfiguration = types.SimpleNamespace(  # type: ignore[attr-defined]
        DEFAULT="T_DEFAULT", RSE="T_RSE", NRSE="T_NRSE", DIFF="T_DIFF", PSEUDO_DIFF="T_PSEUDO_DIFF")
    readers = types.ModuleType("nidaqmx.stream_readers")
    readers.AnalogMultiChannelReader = AnalogMultiChannelReader  # type: ignore[attr-defined]
    writers = types.ModuleType("nidaqmx.stream_writers")
    writers.AnalogSingleChannelWriter = AnalogSingleChannelWriter  # type: ignore[attr-defined]
    return {"nidaqmx": root, "nidaqmx.system": system, "nidaqmx.errors": errors, "nidaqmx.constants": constants,
            "nidaqmx.stream_readers": readers, "nidaqmx.stream_writers": writers}


def _install(monkeypatch: pytest.MonkeyPatch, mods: dict[str, types.ModuleType]) -> None:
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)


def test_fake_driver_task_setup_and_io(monkeypatch: pytest.MonkeyPatch) -> None:
    mods = _fake_nidaqmx(["Dev1"])
    _install(monkeypatch, mods)
    be = NidaqBackend(load_rig(EXAMPLE), period_ns=100_000)
    be.open()
    log = mods["nidaqmx"].log  # type: ignore[attr-defined]
    # the example wires both inputs differentially: the terminal configuration reaches DAQmx
    assert ("ai", "Dev1/ai0", -10.0, 10.0, "T_DIFF") in log and ("ai", "Dev1/ai1", -10.0, 10.0, "T_DIFF") in log
    assert ("ao", "Dev1/ao0", -10.0, 10.0) in log and ("di", "Dev1/port0/line0") in log
    assert ("timing", 10_000.0, "HWTSP", None) in log
    assert ("timing", 10_000.0, "HWTSP", "/Dev1/ai/SampleClock") in log
    assert log.index(("start", "puncture-rt-ao")) < log.index(("start", "puncture-rt-ai"))
    ain = AnalogIn()
    for _ in range(3):
        assert be.wait_sample() is Status.OK
    assert be.late_cycles == 1
    assert be.read(123, ain) is Status.OK and (ain.force_V, ain.position_V, ain.t_ns) == (1.5, -2.0, 123)
    assert be.write(0.25) is Status.OK and ("write", 0.25) in log
    be.close()
    be.close()
    assert ("close", "puncture-rt-ai") in log


def test_fake_driver_missing_device(monkeypatch: pytest.MonkeyPatch) -> None:
    _install(monkeypatch, _fake_nidaqmx(["Dev7"]))
    with pytest.raises(HardwareError, match="device 'Dev1' not found.*Dev7"):
        NidaqBackend(load_rig(EXAMPLE), period_ns=100_000).open()


def test_fake_driver_not_installed(monkeypatch: pytest.MonkeyPatch) -> None:
    _install(monkeypatch, _fake_nidaqmx(["Dev1"], fail=_FakeNotFound("no driver\nmore lines")))
    with pytest.raises(HardwareError, match="NI-DAQmx driver is not installed"):
        NidaqBackend(load_rig(EXAMPLE), period_ns=100_000).open()


def test_fake_driver_error_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    _install(monkeypatch, _fake_nidaqmx(["Dev1"], fail=_FakeDaqError("Task failed\nStatus Code: -200220")))
    with pytest.raises(HardwareError) as err:
        NidaqBackend(load_rig(EXAMPLE), period_ns=100_000).open()
    assert str(err.value) == "nidaq backend: Task failed"


def test_run_without_driver_fails_at_start_and_creates_nothing(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.run(
        [sys.executable, "-m", "puncture_rt.cli.main", "run", str(REPO / "configs" / "paper-cosine.toml"),
         "--rig", str(EXAMPLE), "--out", str(out), "--no-rt", "--set", "telemetry.enabled=false"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 3, proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "nidaq" in lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def _has_device() -> bool:
    try:
        import nidaqmx  # noqa: F401
        from nidaqmx.system import System

        return any(d.name == "Dev1" for d in System.local().devices)
    except Exception:  # noqa: BLE001 - any failure means: no usable device
        return False


@pytest.mark.hardware
@pytest.mark.skipif(not _has_device(), reason="no NI-DAQmx device Dev1")
def test_hardware_open_read_write() -> None:  # pragma: no cover - needs the rig
    rig = make_rig(load_rig(EXAMPLE), period_ns=100_000)
    rig.open()
    try:
        ain = AnalogIn()
        for k in range(100):
            assert rig.wait_sample() is Status.OK
            assert rig.backend.read(k * 100_000, ain) is Status.OK
            assert rig.backend.write(0.0) is Status.OK
    finally:
        rig.close()


def test_cli_error_shows_the_extra_to_install_verbatim(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The one-line error keeps "[nidaq]" (rich markup once swallowed it) and creates no file."""
    from typer.testing import CliRunner

    from puncture_rt.cli.main import app

    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # as if not installed
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["run", str(REPO / "configs" / "paper-cosine.toml"), "--rig", str(EXAMPLE)])
    assert res.exit_code == 3, res.output
    assert "puncture-rt[nidaq]" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "runs").exists()

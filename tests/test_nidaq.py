"""NI-DAQmx backend without hardware: the real nidaqmx Python layer over a stub of the C library.

``tests/nidaq_stub.py`` replaces only the DAQmx C functions, each checked against its
NIDAQmx.h prototype, and models a PCIe-6321: a virtual AI sample clock, HWTSP AO latched
at each edge, on-demand writes, a watchdog. The tests follow what the amplifier sees
(``stub.ao``) through open, the ticks, a late clock, missed clocks, DAQmx errors, an
exception out of the loop and close. Nothing here has run on NI hardware; the hardware
test is skipped without a device (see docs/realtime.md for an NI MAX simulated device).
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
import pytest

nidaqmx = pytest.importorskip("nidaqmx")  # in the `test` extra; the NI driver is not needed
pytest.importorskip("nidaqmx.stream_readers")
pytest.importorskip("nidaqmx.stream_writers")

from nidaq_stub import StubDevice, StubLib, installed  # noqa: E402

from puncture_rt.config.controller import ControllerName  # noqa: E402
from puncture_rt.config.loading import load_rig, resolve  # noqa: E402
from puncture_rt.config.rig import RigConfig  # noqa: E402
from puncture_rt.core.errors import DaqError, DaqNotFoundError, HardwareError, PunctureError  # noqa: E402
from puncture_rt.hal.base import AnalogIn, Status  # noqa: E402
from puncture_rt.hal.nidaq import NidaqBackend, channel_map, channel_path  # noqa: E402
from puncture_rt.hal.rig import make_rig  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "hal" / "nidaq-example.toml"
AO = "Dev1/ao0"
RT_CONV_LATE, RT_WAIT_MODE, RT_REPORT_MISSED = 0x22EE, 0x22EF, 0x2319


@pytest.fixture
def stub() -> Iterator[StubLib]:
    lib = StubLib()
    with installed(lib):
        yield lib
    assert lib.violations == [], lib.violations  # no call broke a NIDAQmx.h prototype


def _rig(**nidaq: Any) -> RigConfig:
    rig = load_rig(EXAMPLE)
    if nidaq:
        rig = rig.model_copy(update={"nidaq": rig.nidaq.model_copy(update=nidaq)})
    return rig


def _failsafe_rig(timeout_s: float = 0.05) -> RigConfig:
    from puncture_rt.config.rig import Failsafe

    return _rig(failsafe=Failsafe(line="port0/line1", enable_level="high", watchdog_timeout_s=timeout_s))


def _task(stub: StubLib, name: str) -> Any:
    return next(t for t in stub.tasks.values() if t.name == name)


# ---------------------------------------------------------------- names, no driver
def test_channel_path() -> None:
    assert channel_path("Dev1", "ai0") == "Dev1/ai0"
    assert channel_path("Dev1", " ao0 ") == "Dev1/ao0"
    assert channel_path("Dev1", "port0/line0") == "Dev1/port0/line0"
    assert channel_path("Dev1", "Dev2/ai3") == "Dev2/ai3"
    assert channel_path("Dev1", "PXI1Slot2/ai0") == "PXI1Slot2/ai0"
    with pytest.raises(HardwareError):
        channel_path("Dev1", "  ")


def test_example_rig_channel_map() -> None:
    rig = load_rig(EXAMPLE)
    assert rig.backend.value == "nidaq" and rig.nidaq.failsafe is None  # off unless configured
    assert channel_map(rig) == {"force": "Dev1/ai0", "position": "Dev1/ai1", "command": "Dev1/ao0",
                                "position_alarm": "Dev1/port0/line0", "failsafe": None}
    assert channel_map(_failsafe_rig())["failsafe"] == "Dev1/port0/line1"


def test_missing_package_is_one_hardware_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # import fails as if not installed
    rig = make_rig(load_rig(EXAMPLE), period_ns=100_000)
    assert rig.hardware_paced
    with pytest.raises(HardwareError) as err:
        rig.open()
    assert "nidaqmx" in str(err.value) and "\n" not in str(err.value)
    assert err.value.exit_code == 3


def test_missing_driver_is_a_daq_error() -> None:
    """The real nidaqmx without NI's C library (this machine): our DaqNotFoundError, a DaqError."""
    if _has_device():  # pragma: no cover - a machine with the driver
        pytest.skip("the NI-DAQmx driver is installed")
    with pytest.raises(DaqNotFoundError) as err:
        NidaqBackend(load_rig(EXAMPLE)).open()
    assert isinstance(err.value, DaqError) and isinstance(err.value, PunctureError)
    assert "driver is not installed" in str(err.value) and "\n" not in str(err.value)
    assert err.value.exit_code == 3


def test_unsupported_nidaqmx_version(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("importlib.metadata.version", lambda name: "2.0.0")
    with pytest.raises(HardwareError, match=r"nidaqmx 2\.0\.0 is not supported \(need >=1\.0,<1\.8\)"):
        NidaqBackend(load_rig(EXAMPLE)).open()


# ---------------------------------------------------------------- the stub can fail
def test_stub_refuses_a_wrong_signature(stub: StubLib) -> None:
    from nidaqmx._lib import c_bool32, lib_importer

    fn = lib_importer.windll.DAQmxWaitForNextSampleClock
    saved = fn.argtypes
    fn.argtypes = [ctypes.c_void_p, ctypes.c_float, ctypes.POINTER(c_bool32)]  # float32 timeout: wrong
    try:
        with pytest.raises(ctypes.ArgumentError):
            fn(ctypes.c_void_p(1), 0.01, ctypes.pointer(c_bool32()))
    finally:
        fn.argtypes = saved
    assert stub.violations and "do not match" in stub.violations[-1]
    stub.violations.clear()
    with pytest.raises(nidaqmx.errors.DaqFunctionNotSupportedError):
        lib_importer.windll.DAQmxWaitForNextSampleClok  # noqa: B018 - a misspelled C function


def test_autospec_task_has_no_wait_for_next_sample_clock() -> None:
    """The old fake accepted ``Task.wait_for_next_sample_clock``; a double made from the real class does not."""
    task = mock.create_autospec(nidaqmx.Task, instance=True)
    with pytest.raises(AttributeError):
        task.wait_for_next_sample_clock  # noqa: B018
    reader = mock.create_autospec(nidaqmx.stream_readers.AnalogMultiChannelReader, instance=True)
    with pytest.raises(TypeError):
        reader.read_one_sample(np.zeros(2), timeout_s=0.01)  # misspelled keyword


def test_close_order_with_autospec_doubles() -> None:
    """close(): safe write, then AO closed before AI, each step best effort (a failing close goes on)."""
    be = NidaqBackend(load_rig(EXAMPLE))
    calls = mock.Mock()
    ai = mock.create_autospec(nidaqmx.Task, instance=True)
    ao = mock.create_autospec(nidaqmx.Task, instance=True)
    di = mock.create_autospec(nidaqmx.Task, instance=True)
    writer = mock.create_autospec(nidaqmx.stream_writers.AnalogSingleChannelWriter, instance=True)
    calls.attach_mock(ai.close, "ai_close")
    calls.attach_mock(ao.close, "ao_close")
    calls.attach_mock(di.close, "di_close")
    calls.attach_mock(writer.write_one_sample, "write")
    ao.close.side_effect = RuntimeError("driver hiccup")
    be._ai, be._ao, be._di, be._writer = ai, ao, di, writer
    be._started = be._open = True
    be._nidaqmx = nidaqmx
    with mock.patch.object(NidaqBackend, "_backstop") as backstop:
        be.close()
        be.close()
    names = [c[0] for c in calls.mock_calls]
    assert names == ["write", "ao_close", "ai_close", "di_close"]
    assert calls.mock_calls[0] == mock.call.write(be.safe_V, timeout=be.timeout_s)
    assert backstop.call_count == 1


# ---------------------------------------------------------------- open
def test_open_configures_hwtsp_real_time_and_writes_safe_before_start(stub: StubLib) -> None:
    be = NidaqBackend(load_rig(EXAMPLE), period_ns=100_000)
    be.open()
    ai, ao, di = (_task(stub, n) for n in ("puncture-rt-ai", "puncture-rt-ao", "puncture-rt-di"))
    assert ai.chans == ["Dev1/ai0", "Dev1/ai1"] and ai.config == [(10106, -10.0, 10.0)] * 2  # DIFF, ±10 V
    assert ai.mode == ao.mode == 12522 and ai.rate == 10_000.0 and be.accepted_rate_hz == 10_000.0
    assert ai.rt == {RT_CONV_LATE: 1, RT_REPORT_MISSED: 1, RT_WAIT_MODE: 12523}
    assert ao.source == "/Dev1/ai/SampleClock" and ao.rt.get(RT_CONV_LATE) == 1
    assert ai.committed and ao.committed
    assert not ai.started and not ao.started and di.started  # the clock starts at the first tick
    assert ao.pending == be.safe_V == 0.0  # written before start, output at the first edge
    assert stub.ao == {}  # nothing has reached the amplifier yet
    be.close()
    assert stub.tasks == {} and stub.ao == {AO: 0.0}  # closing without a tick: the backstop wrote safe


@pytest.mark.parametrize("mode,value", [("poll", 12524), ("yield", 12525), ("sleep", 12547)])
def test_wait_mode_reaches_daqmx(stub: StubLib, mode: str, value: int) -> None:
    be = NidaqBackend(_rig(wait_mode=mode))
    be.open()
    assert _task(stub, "puncture-rt-ai").rt[RT_WAIT_MODE] == value
    be.close()


def test_missing_device_is_one_line() -> None:
    with installed(StubLib([StubDevice(name="Dev7")])):
        with pytest.raises(DaqError, match=r"device 'Dev1' not found \(devices: Dev7\)$"):
            NidaqBackend(load_rig(EXAMPLE)).open()


def test_usb_device_without_hwtsp_is_refused_with_the_daqmx_code() -> None:
    lib = StubLib([StubDevice(product_type="USB-6361", category=14646, hwtsp=False)])
    with installed(lib):
        with pytest.raises(DaqError) as err:
            NidaqBackend(load_rig(EXAMPLE)).open()
    msg = str(err.value)
    assert err.value.code == -209857 and "DAQmx -209857" in msg and "USB-6361" in msg
    assert "PCIe/PXIe X-series" in msg and "\n" not in msg
    assert lib.tasks == {} and lib.violations == []


def test_rate_daqmx_does_not_accept_is_refused(stub: StubLib) -> None:
    with pytest.raises(DaqError, match=r"accepted a 10000 Hz sample clock for the 9999\.7 Hz loop"):
        NidaqBackend(load_rig(EXAMPLE), period_ns=100_003).open()
    assert stub.tasks == {}


def test_open_error_keeps_the_status_code_and_closes_everything(stub: StubLib) -> None:
    stub.fail_next("DAQmxCreateAOVoltageChan", -200170)
    with pytest.raises(DaqError) as err:
        NidaqBackend(load_rig(EXAMPLE)).open()
    assert err.value.code == -200170 and str(err.value).startswith("nidaq backend: DAQmx -200170: ")
    assert "\n" not in str(err.value) and err.value.exit_code == 3
    assert stub.tasks == {}


# ---------------------------------------------------------------- cycles
def test_first_wait_starts_ao_then_ai_and_latches_the_safe_output(stub: StubLib) -> None:
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    # before the first tick nothing starts implicitly: read and write are refused
    assert be.read(0, AnalogIn()) is Status.ERROR and be.write(1.0) is Status.ERROR
    assert not _task(stub, "puncture-rt-ai").started and _task(stub, "puncture-rt-ao").pending == 0.0
    n0 = len(stub.calls)
    assert be.wait_sample() is Status.OK
    starts = [c for c in stub.calls[n0:] if c == "DAQmxStartTask"]
    assert len(starts) == 2 and _task(stub, "puncture-rt-ao").started and _task(stub, "puncture-rt-ai").started
    assert stub.ao_log == [(1, AO, 0.0)]  # the safe value, at the first edge
    be.close()


def test_lifecycle_hooks_start_and_stop_around_the_ticks(stub: StubLib) -> None:
    """Rig.activate (just before the first tick) starts AO then AI and writes safe; deactivate stops them."""
    rig = make_rig(load_rig(EXAMPLE), period_ns=100_000)
    be = rig.backend
    assert isinstance(be, NidaqBackend)
    rig.open()
    n0 = len(stub.calls)
    assert rig.activate(0.0) is Status.OK  # the supervisor's safe voltage, piezo V
    starts = [c for c in stub.calls[n0:] if c == "DAQmxStartTask"]
    assert len(starts) == 2 and _task(stub, "puncture-rt-ai").started and _task(stub, "puncture-rt-ao").started
    for _ in range(3):
        assert rig.wait_sample() is Status.OK
        assert rig.write(30.0) is Status.OK  # piezo V: 2 V at the DAQ (gain 15)
    assert rig.wait_sample() is Status.OK and stub.ao[AO] == pytest.approx(2.0)
    assert rig.deactivate(0.0) is Status.OK
    assert stub.ao[AO] == 0.0  # latched by the AI clock during the one-period wait
    assert not _task(stub, "puncture-rt-ai").started and not _task(stub, "puncture-rt-ao").started
    assert rig.wait_sample() is Status.ERROR  # stopped: no lazy restart
    assert be.deactivate() is Status.OK  # twice (a write into the stopped task is an ERROR: nothing to latch it)
    assert rig.activate(0.0) is Status.OK and rig.wait_sample() is Status.OK  # on_activate again
    rig.close()
    assert stub.tasks == {} and stub.ao[AO] == 0.0


def test_cycle_read_write_and_what_the_amplifier_sees(stub: StubLib) -> None:
    stub.ai_fn = lambda ch, edge, ao: (0.5 if ch.endswith("ai0") else -0.25) + 1e-3 * edge
    stub.di["Dev1/port0/line0"] = True
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    ain = AnalogIn()
    seen = []
    for k in range(1, 6):
        assert be.wait_sample() is Status.OK and be.missed_clocks == 0
        seen.append(stub.ao[AO])  # latched at this edge: the previous tick's command
        assert be.read(k * 100_000, ain) is Status.OK
        assert (ain.force_V, ain.position_V, ain.position_alarm, ain.t_ns) == \
            pytest.approx((0.5 + 1e-3 * k, -0.25 + 1e-3 * k, True, k * 100_000))
        assert be.write(0.1 * k) is Status.OK
    assert seen == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    per_cycle = stub.calls[-4:]
    assert per_cycle == ["DAQmxWaitForNextSampleClock", "DAQmxReadAnalogF64", "DAQmxReadDigitalLines",
                         "DAQmxWriteAnalogScalarF64"]  # no implicit start/stop, no queries per cycle
    be.close()
    assert stub.ao[AO] == 0.0 and stub.tasks == {}


def test_late_and_missed_clocks_are_counted_not_errors(stub: StubLib) -> None:
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    stub.late(3, 1)   # the wait for edge 3 finds 1 edge passed
    stub.late(7, 4)   # later, 4 edges lost (DAQmx -209803 without the real-time properties)
    missed = []
    for _ in range(6):
        assert be.wait_sample() is Status.OK
        missed.append(be.missed_clocks)
    assert missed == [0, 0, 1, 0, 0, 4]
    assert be.late_cycles == 2 and be.missed_clocks_total == 5 and stub.edge == 11
    # without ConvertLateErrorsToWarnings DAQmx returns the error code: still a late clock, not ERROR
    stub.fail_next("DAQmxWaitForNextSampleClock", -209803)
    assert be.wait_sample() is Status.OK and be.missed_clocks >= 1 and be.late_cycles == 3
    be.close()


def test_daq_errors_and_python_exceptions_in_a_cycle_are_statuses(stub: StubLib) -> None:
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    ain = AnalogIn()
    assert be.wait_sample() is Status.OK
    stub.fail_next("DAQmxReadAnalogF64", -200279)
    assert be.read(0, ain) is Status.ERROR
    assert isinstance(be.last_error, nidaqmx.errors.DaqError) and be.last_error.error_code == -200279
    for exc in (TypeError("bad buffer"), AttributeError("gone")):
        stub.fail_next("DAQmxWriteAnalogScalarF64", exc)
        assert be.write(0.2) is Status.ERROR and be.last_error is exc
        stub.fail_next("DAQmxWaitForNextSampleClock", exc)
        assert be.wait_sample() is Status.ERROR
    stub.fail_next("DAQmxWaitForNextSampleClock", -200474)  # timeout: no clock
    assert be.wait_sample() is Status.ERROR
    assert be.read(0, ain) is Status.OK and be.write(0.3) is Status.OK  # recovers when the driver does
    assert be.errors == 6
    be.close()
    assert stub.ao[AO] == 0.0
    # after close: statuses, never exceptions
    assert be.wait_sample() is Status.ERROR and be.read(0, ain) is Status.ERROR and be.write(1.0) is Status.ERROR
    assert stub.ao[AO] == 0.0


def test_close_writes_safe_then_closes_ao_then_ai_then_backstop(stub: StubLib) -> None:
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    for k in range(3):
        be.wait_sample()
        be.write(0.7)
    be.wait_sample()
    assert stub.ao[AO] == 0.7
    n0 = len(stub.calls)
    be.close()
    tail = [c for c in stub.calls[n0:] if c in ("DAQmxWriteAnalogScalarF64", "DAQmxClearTask", "DAQmxCreateTask")]
    assert tail == ["DAQmxWriteAnalogScalarF64",                 # safe value into the running HWTSP task
                    "DAQmxClearTask", "DAQmxClearTask", "DAQmxClearTask",  # AO, then AI, then DI
                    "DAQmxCreateTask", "DAQmxWriteAnalogScalarF64", "DAQmxClearTask"]  # on-demand backstop
    assert [v for _, ch, v in stub.ao_log if ch == AO][-1] == 0.0 and stub.tasks == {}
    be.close()  # twice: nothing happens
    assert stub.tasks == {}


def test_failsafe_line_and_watchdog(stub: StubLib) -> None:
    line = "Dev1/port0/line1"
    be = NidaqBackend(_failsafe_rig(timeout_s=0.05))
    be.open()
    wdt = _task(stub, "puncture-rt-watchdog")
    assert wdt.wdt_states == {line: 10214} and wdt.wdt_timeout_s == 0.05  # expires to LOW (inhibit)
    assert stub.lines == {line: False} and not wdt.started  # inhibited until the loop starts
    for _ in range(2000):  # 0.2 s of ticks, 4x the timeout: the loop keeps resetting it
        assert be.wait_sample() is Status.OK
        be.write(0.4)
    assert stub.lines[line] is True and not stub.expired
    be.close()
    assert stub.lines[line] is False and stub.ao[AO] == 0.0


def test_failsafe_inhibits_the_amplifier_when_the_process_dies(stub: StubLib) -> None:
    line = "Dev1/port0/line1"
    be = NidaqBackend(_failsafe_rig(timeout_s=0.05))
    be.open()
    for _ in range(100):
        be.wait_sample()
        be.write(0.9)
    be.wait_sample()
    assert stub.lines[line] is True and stub.ao[AO] == 0.9
    stub.advance(0.06)  # the process is killed: nobody calls, the clock and the watchdog go on
    assert stub.expired and stub.lines[line] is False  # the device inhibited the amplifier by itself
    assert stub.ao[AO] == 0.9  # ... while the AO still holds the last command: why the line is needed
    be.close()


# ---------------------------------------------------------------- the whole `run` path
def _run_cfg(*extra: str) -> Any:
    return resolve(str(REPO / "configs" / "paper-cosine.toml"), rig_path=str(EXAMPLE),
                   overrides=["telemetry.enabled=false", *extra])


def _ao_values(stub: StubLib) -> list[tuple[int, float]]:
    return [(edge, v) for edge, ch, v in stub.ao_log if ch == AO]


def _check_amplifier(stub: StubLib, arm_edges: int) -> None:
    log = _ao_values(stub)
    assert log[0] == (1, 0.0)  # the first thing the amplifier sees: the safe output, at the first edge
    assert all(v == 0.0 for e, v in log if e <= arm_edges)  # armed: safe
    assert all(abs(v) <= 10.0 for _, v in log)  # inside the AO range
    assert log[-1][1] == 0.0 and stub.ao[AO] == 0.0 and stub.tasks == {}  # after the run: safe, all closed


def test_run_on_the_example_rig_late_clock_then_missed_clocks_trip_the_watchdog(stub: StubLib, tmp_path: Path) -> None:
    stub.late(1500, 1)    # one late clock while running: counted, the run goes on
    stub.late(3000, 30)   # a 3 ms stall: 30 clocks missed > missed_deadlines_max = 20
    out = tmp_path / "ni.mcap"
    s = _run_run(_run_cfg(), out, 1.0)
    assert s["backend"] == "nidaq" and s["overrun"] == "hardware_paced"
    assert s["final_state"] == "fault" and s["fault"]["check"] == "watchdog_missed_deadlines"
    assert s["fault"]["value"] == 30.0
    assert s["timing"]["missed_periods"] == 31 and s["timing"]["late_ticks"] == 2
    assert s["timing"]["pace_errors"] == 0
    assert s["fault"]["t_ns"] == 3029 * 100_000  # hardware time: edge 3030 is tick time 3029 periods
    log = _ao_values(stub)
    running = [v for e, v in log if 600 < e < 3000]
    assert running and max(abs(v) for v in running) > 0.0  # the controller did drive the amplifier
    _check_amplifier(stub, arm_edges=500)
    assert out.exists()


def test_run_that_finishes_ramps_to_safe_and_closes(stub: StubLib, tmp_path: Path) -> None:
    stub.late(1200, 2)  # two clocks lost while running: counted, below the watchdog
    s = _run_run(_run_cfg(), tmp_path / "ok.mcap", 0.2)
    assert s["final_state"] == "finished" and s["fault"] is None
    assert s["timing"]["missed_periods"] == 2 and s["timing"]["running_missed_periods"] == 2
    log = _ao_values(stub)
    # the wait for edge 1200 found 1200..1202 passed: the pending command went out at 1200, the
    # two lost edges repeat it, and the next command comes at 1203
    assert [e for e, _ in log if 1199 < e < 1204] == [1200, 1203]
    assert any(v != 0.0 for e, v in log if e > 1203)
    _check_amplifier(stub, arm_edges=500)


def test_run_daq_error_faults_to_safe(stub: StubLib, tmp_path: Path) -> None:
    reads = [0]

    def ai(ch: str, edge: int, ao: dict[str, float]) -> float:
        reads[0] += 1
        if edge == 2000 and ch.endswith("ai0"):
            stub.fail_next("DAQmxReadAnalogF64", -200279)  # the next read fails in the driver
        return 0.0

    stub.ai_fn = ai
    s = _run_run(_run_cfg(), tmp_path / "e.mcap", 1.0)
    assert s["final_state"] == "fault" and s["fault"]["check"] == "hal_read_error"
    _check_amplifier(stub, arm_edges=500)


def test_run_exception_out_of_the_loop_leaves_the_amplifier_safe(stub: StubLib, tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from puncture_rt.run.clocks.fixed_rate import FixedRateClock

    orig = FixedRateClock.run

    def crashing(self: FixedRateClock, tick: Any, **kw: Any) -> None:
        orig(self, tick, max_ticks=2500)
        raise RuntimeError("bug in the host code")

    monkeypatch.setattr(FixedRateClock, "run", crashing)
    with pytest.raises(RuntimeError, match="bug in the host code"):
        _run_run(_run_cfg(), tmp_path / "x.mcap", 1.0)
    assert _ao_values(stub)[-2][1] != 0.0  # it was driving when the exception hit
    _check_amplifier(stub, arm_edges=500)


def _run_run(cfg: Any, out: Path, duration_s: float) -> dict[str, Any]:
    from puncture_rt.service.realtime import run

    return run(cfg, controller=ControllerName("artdic"), duration_s=duration_s, out_path=out, rt=False)


def test_run_without_driver_fails_at_start_and_creates_nothing(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    proc = subprocess.run(
        [sys.executable, "-m", "puncture_rt.cli.main", "run", str(REPO / "configs" / "paper-cosine.toml"),
         "--rig", str(EXAMPLE), "--out", str(out), "--no-rt", "--set", "telemetry.enabled=false"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120, env=env)
    if _has_device():  # pragma: no cover - a machine with the driver
        pytest.skip("the NI-DAQmx driver is installed")
    assert proc.returncode == 3, proc.stderr
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "nidaq" in lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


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


# ---------------------------------------------------------------- real hardware
def _device() -> str | None:
    """The NI device to test on: $PUNCTURE_RT_NI_DEVICE or Dev1, when the driver sees it."""
    name = os.environ.get("PUNCTURE_RT_NI_DEVICE", "Dev1")
    try:
        from nidaqmx.system import System

        return name if name in System.local().devices.device_names else None
    except Exception:  # noqa: BLE001 - any failure means: no usable device
        return None


def _has_device() -> bool:
    return _device() is not None


@pytest.mark.hardware
@pytest.mark.skipif(not _has_device(), reason="no NI-DAQmx device (driver or Dev1 missing)")
def test_hardware_open_pace_read_write_close() -> None:  # pragma: no cover - needs the driver
    rig_cfg = load_rig(EXAMPLE)
    rig_cfg = rig_cfg.model_copy(update={"channels": rig_cfg.channels.model_copy(update={"device": _device()})})
    rig = make_rig(rig_cfg, period_ns=100_000)
    be = rig.backend
    assert isinstance(be, NidaqBackend)
    rig.open()
    try:
        ain = AnalogIn()
        for k in range(10_000):  # 1 s
            assert rig.wait_sample() is Status.OK
            assert be.read(k * 100_000, ain) is Status.OK
            assert be.write(0.0) is Status.OK
        assert be.accepted_rate_hz == 10_000.0
    finally:
        rig.close()
    assert be.errors == 0


def test_late_warnings_from_read_and_write_do_not_print_from_the_loop(stub: StubLib) -> None:
    """209800/209801 come back from read/write under ConvertLateErrorsToWarnings; the wait counts lateness."""
    import warnings

    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    ain = AnalogIn()
    be.wait_sample()
    with warnings.catch_warnings(record=True) as seen:
        stub.fail_next("DAQmxReadAnalogF64", 209800)
        assert be.read(0, ain) is Status.OK
        stub.fail_next("DAQmxWriteAnalogScalarF64", 209801)
        assert be.write(0.1) is Status.OK
        stub.fail_next("DAQmxWriteAnalogScalarF64", 200015)  # any other warning still reaches the user
        assert be.write(0.1) is Status.OK
    assert [w.category.__name__ for w in seen] == ["DaqWarning"]
    be.close()


def test_the_example_failsafe_block_is_valid_when_uncommented(tmp_path: Path) -> None:
    """The rig file documents [nidaq.failsafe] commented out; uncommented, it loads as written."""
    lines = EXAMPLE.read_text().splitlines()
    start = lines.index("# [nidaq.failsafe]")
    block = [ln[2:] for ln in lines[start:start + 4]]
    rig_file = tmp_path / "fs.toml"
    rig_file.write_text("\n".join(lines[:start] + block + lines[start + 4:]) + "\n")
    rig = load_rig(rig_file)
    assert rig.nidaq.failsafe is not None
    assert (rig.nidaq.failsafe.line, rig.nidaq.failsafe.enable_level, rig.nidaq.failsafe.watchdog_timeout_s) == \
        ("port0/line1", "high", 0.05)

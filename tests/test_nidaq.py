"""NI-DAQmx backend without hardware: the real nidaqmx Python layer over a stub of the C library.

``tests/nidaq_stub.py`` replaces only the DAQmx C functions, each checked against its
NIDAQmx.h prototype, calling convention and NI's enums, and models a PCIe-6321 in virtual
time (warm-up masking, start cost, late waits, HWTSP AO latched at each edge, the
watchdog, a kill with or without the driver's cleanup). The tests follow what the
amplifier sees (``stub.ao``) through open, the ticks, late and missed clocks, DAQmx
errors, a watchdog expiry, an exception out of the loop and close; the mutation tests at
the end show the checks catch AI started before AO, ``isLate`` ignored, the watchdog
never reset and a wrong wait prototype. Nothing here has run on NI hardware; the
hardware tests skip without a device (docs/realtime.md, "Bench bring-up").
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
from puncture_rt.hal import _nidaq_c as C  # noqa: E402
from puncture_rt.hal import nidaq as nidaq_mod  # noqa: E402
from puncture_rt.hal.nidaq import NidaqBackend, channel_map, channel_path  # noqa: E402
from puncture_rt.hal.rig import make_rig  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "hal" / "nidaq-example.toml"
AO = "Dev1/ao0"
RT_CONV_LATE, RT_WAIT_MODE, RT_REPORT_MISSED, RT_WARMUP = 0x22EE, 0x22EF, 0x2319, 0x22ED


@pytest.fixture
def stub(monkeypatch: pytest.MonkeyPatch) -> Iterator[StubLib]:
    lib = StubLib()
    monkeypatch.setattr(nidaq_mod, "host_clock_ns", lib.clock_ns)  # the backend's host clock: virtual time
    with installed(lib):
        yield lib
    assert lib.violations == [], lib.violations  # no call broke a NIDAQmx.h prototype or NI's enums


def _rig(**nidaq: Any) -> RigConfig:
    rig = load_rig(EXAMPLE)
    if nidaq:
        rig = rig.model_copy(update={"nidaq": rig.nidaq.model_copy(update=nidaq)})
    return rig


FS_LINE, HB_LINE = "Dev1/port1/line0", "Dev1/port1/line1"


def _failsafe_rig(timeout_s: float = 0.05, heartbeat: bool = False) -> RigConfig:
    from puncture_rt.config.rig import Failsafe, Heartbeat

    return _rig(failsafe=Failsafe(line="port1/line0", enable_level="high", watchdog_timeout_s=timeout_s),
                heartbeat=Heartbeat(line="port1/line1", timeout_s=0.001) if heartbeat else None)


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
                                "position_alarm": "Dev1/port0/line0", "failsafe": None, "heartbeat": None}
    assert channel_map(_failsafe_rig(heartbeat=True))["failsafe"] == FS_LINE
    assert channel_map(_failsafe_rig(heartbeat=True))["heartbeat"] == HB_LINE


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
    # no ReportMissedSamp (it does not affect the wait); warm-up set explicitly; WaitMode3
    assert ai.rt == {RT_CONV_LATE: 1, RT_WARMUP: 0, RT_WAIT_MODE: 12523}
    assert ai.conv_rate == 250_000.0 == be.conv_rate_hz  # the device's fastest convert clock
    assert ao.source == "/Dev1/ai/SampleClock" and ao.rt.get(RT_CONV_LATE) == 1
    # AO min/max = the amplifier's commandable interval / gain: [-20, 150] V / 15
    assert ao.limits == pytest.approx((-20.0 / 15.0, 10.0)) == (be.ao_min_V, be.ao_max_V)
    assert ai.committed and ao.committed
    assert not ai.started and not ao.started and di.started  # the clock starts at the first tick
    assert ao.pending == be.safe_V == 0.0  # written before start, output at the first edge
    assert stub.ao == {}  # nothing has reached the amplifier yet
    be.close()
    assert stub.tasks == {} and stub.ao == {AO: 0.0}  # closing without a tick: the backstop wrote safe


@pytest.mark.parametrize("mode,value", [("wait_for_interrupt", 12523), ("poll", 12524)])
def test_wait_mode_reaches_daqmx(stub: StubLib, mode: str, value: int) -> None:
    be = NidaqBackend(_rig(wait_mode=mode))
    be.open()
    assert _task(stub, "puncture-rt-ai").rt[RT_WAIT_MODE] == value
    be.close()


def test_wait_modes_are_exactly_nis_enum() -> None:
    """The offered modes are WaitMode3 from NI's metadata, the stub's copy of it and nidaqmx's own."""
    from nidaq_stub import NI_ENUMS

    assert set(C.WAIT_MODE_VALUE.values()) == NI_ENUMS["WaitMode3"] == {12523, 12524}
    assert {m.value for m in nidaqmx.constants.WaitMode} >= NI_ENUMS["WaitMode3"]


@pytest.mark.parametrize("mode", ["yield", "sleep"])
def test_wait_modes_outside_waitmode3_are_refused_in_the_rig_file(tmp_path: Path, mode: str) -> None:
    from puncture_rt.core.errors import ConfigError

    text = EXAMPLE.read_text().replace('wait_mode = "wait_for_interrupt"', f'wait_mode = "{mode}"')
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_rig(bad)
    assert "wait_mode" in str(err.value) and err.value.exit_code == 2


def test_stub_refuses_a_wait_mode_outside_waitmode3(stub: StubLib, monkeypatch: pytest.MonkeyPatch) -> None:
    """The old value 12525 ("yield") is what a real driver refuses with -200077 at open."""
    from puncture_rt.config.rig import WaitMode

    monkeypatch.setitem(C.WAIT_MODE_VALUE, WaitMode.POLL, 12525)
    with pytest.raises(DaqError) as err:
        NidaqBackend(_rig(wait_mode="poll")).open()
    assert err.value.code == -200077 and "task puncture-rt-ai" in str(err.value)
    assert stub.violations and "WaitMode3" in stub.violations[-1]
    stub.violations.clear()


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
    assert err.value.code == -200170
    assert str(err.value).startswith("nidaq backend: DAQmx -200170 (device Dev1, task puncture-rt-ao, "
                                     "channel Dev1/ao0): ")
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


def _check_missed_clocks(stub: StubLib, be: NidaqBackend) -> None:
    """Late waits counted from isLate and the host clock; the first wait is the baseline."""
    stub.late(3, 1, late_by_s=5e-6)  # one edge lost, called 5 µs after the next: only isLate tells
    stub.late(6, 4)                  # 4 edges lost, called 25 µs after: the host clock counts 4
    stub.late(8, 40)                 # a 4 ms stall
    missed = []
    for _ in range(8):
        assert be.wait_sample() is Status.OK
        missed.append(be.missed_clocks)
    assert missed == [0, 0, 1, 0, 0, 4, 0, 40]
    assert be.late_cycles == 3 and be.missed_clocks_total == 45


@pytest.mark.parametrize("late_status", ["silent", "warning"])
def test_late_and_missed_clocks_are_counted_not_errors(monkeypatch: pytest.MonkeyPatch, late_status: str) -> None:
    lib = StubLib(late_status=late_status)  # what a late wait returns is a bench question: both
    monkeypatch.setattr(nidaq_mod, "host_clock_ns", lib.clock_ns)
    with installed(lib):
        be = NidaqBackend(load_rig(EXAMPLE))
        be.open()
        _check_missed_clocks(lib, be)
        # without ConvertLateErrorsToWarnings DAQmx returns the error code: still a late clock, not ERROR
        lib.fail_next("DAQmxWaitForNextSampleClock", -209803)
        assert be.wait_sample() is Status.OK and be.missed_clocks >= 1 and be.late_cycles == 4
        be.close()
    assert lib.violations == []


def test_first_wait_is_the_baseline_not_a_burst_of_misses(stub: StubLib) -> None:
    """AI start to the first wait takes time (start cost, the watchdog start): not counted as missed."""
    stub.start_cost_s = 2e-3  # 20 periods pass while the tasks start
    be = NidaqBackend(_failsafe_rig())
    be.open()
    assert be.activate() is Status.OK
    assert stub.edge >= 20
    assert be.wait_sample() is Status.OK and be.missed_clocks == 0
    for _ in range(200):
        assert be.wait_sample() is Status.OK and be.missed_clocks == 0
    be.close()


def test_warmup_is_set_and_the_host_clock_sees_what_it_hides(stub: StubLib) -> None:
    """DAQmx hides lateness for NumOfWarmupIters waits (100 by default): the host clock does not."""
    be = NidaqBackend(_rig(warmup_iters=100))
    be.open()
    assert _task(stub, "puncture-rt-ai").rt[RT_WARMUP] == 100
    stub.late(50, 30)  # inside DAQmx's warm-up: isLate stays False
    got = []
    for _ in range(60):
        assert be.wait_sample() is Status.OK
        got.append(be.missed_clocks)
    assert got[49] == 30 and sum(got) == 30  # counted once, where it happened, not dumped later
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


def _check_failsafe_holds(stub: StubLib, be: NidaqBackend, ticks: int = 2000) -> None:
    """``ticks`` on-time ticks (0.2 s, 4x the watchdog timeout): the watchdog never expires."""
    for _ in range(ticks):
        assert be.wait_sample() is Status.OK
        assert be.write(0.4) is Status.OK
    assert stub.lines[FS_LINE] is True and not stub.expired and be.fault_check == ""


def test_failsafe_line_and_watchdog(stub: StubLib) -> None:
    be = NidaqBackend(_failsafe_rig(timeout_s=0.05))
    be.open()
    wdt = _task(stub, "puncture-rt-watchdog")
    assert wdt.wdt_states == {FS_LINE: 10214} and wdt.wdt_timeout_s == 0.05  # expires to LOW (inhibit)
    assert stub.lines == {FS_LINE: False} and not wdt.started  # inhibited until the loop starts
    _check_failsafe_holds(stub, be)
    be.close()
    assert stub.lines[FS_LINE] is False and stub.ao[AO] == 0.0
    assert not be.watchdog_cleared and be.notes() == []


def test_watchdog_expiry_mid_run_is_an_immediate_fault(stub: StubLib) -> None:
    """A stall past the watchdog's timeout: the device inhibits, and the very next tick is ERROR."""
    be = NidaqBackend(_failsafe_rig(timeout_s=0.001))  # 10 periods
    be.open()
    stub.late(100, 15)  # 1.5 ms stall: below the 20-deadline trip, past the watchdog
    for _ in range(99):
        assert be.wait_sample() is Status.OK and be.write(0.4) is Status.OK
    assert be.wait_sample() is Status.ERROR  # the stalled wait: the watchdog expired
    assert stub.expired and stub.lines[FS_LINE] is False
    assert be.fault_check == "watchdog_expired" and "watchdog_timeout_s" in be.fault_hint
    assert be.write(0.0) is Status.ERROR and stub.ao_log  # the write is made (safe), the status says fault
    assert be.wait_sample() is Status.ERROR  # and stays so: never a silent recovery
    assert any("expired" in n for n in be.notes())
    be.close()


def test_an_expired_watchdog_left_by_a_previous_run_is_cleared_at_open(stub: StubLib) -> None:
    be = NidaqBackend(_failsafe_rig(timeout_s=0.001))
    be.open()
    for _ in range(10):
        be.wait_sample()
    stub.kill(driver_cleans_up=False)
    stub.advance(0.01)
    assert stub.expired
    stub.tasks.clear()  # the dead process's handles are gone; the device stays expired
    stub.killed = False
    be2 = NidaqBackend(_failsafe_rig())
    be2.open()  # without the clear, the inhibit write would fail with -200678
    assert be2.watchdog_cleared and not stub.expired
    assert be2.notes() and "had expired" in be2.notes()[0]
    _check_failsafe_holds(stub, be2, ticks=100)
    be2.close()


@pytest.mark.parametrize("driver_cleans_up", [False, True])
def test_what_holds_the_piezo_after_kill_9(stub: StubLib, driver_cleans_up: bool) -> None:
    """kill -9 mid-run, both ways the driver may handle it. The DAQmx watchdog alone protects
    only when the tasks survive; the heartbeat's monostable protects either way."""
    from nidaq_stub import Monostable

    be = NidaqBackend(_failsafe_rig(timeout_s=0.05, heartbeat=True))
    be.open()
    mono = Monostable(stub, HB_LINE, timeout_s=0.001)
    for _ in range(100):
        be.wait_sample()
        be.write(0.9)
        assert mono.output()  # toggled every tick: the monostable holds the amplifier allowed
    be.wait_sample()
    assert stub.lines[FS_LINE] is True and stub.ao[AO] == 0.9
    stub.kill(driver_cleans_up=driver_cleans_up)
    stub.advance(0.06)  # nobody calls; the clock (if its task survived) and the watchdog go on
    assert stub.ao[AO] == 0.9  # the AO holds the last command either way: why the lines are needed
    watchdog_inhibited = stub.lines[FS_LINE] is False
    assert watchdog_inhibited is (not driver_cleans_up)  # cleared tasks: the watchdog went with them
    assert not mono.output()  # the heartbeat stopped: the amplifier is inhibited in both cases
    be.close()


def test_heartbeat_toggles_every_tick(stub: StubLib) -> None:
    be = NidaqBackend(_failsafe_rig(heartbeat=True))
    be.open()
    assert _task(stub, "puncture-rt-watchdog").wdt_states == {FS_LINE: 10214, HB_LINE: 10214}
    n0 = len([1 for _, ch, _ in stub.line_log if ch == HB_LINE])
    for _ in range(50):
        assert be.wait_sample() is Status.OK
    toggles = [v for _, ch, v in stub.line_log if ch == HB_LINE][n0:]
    assert len(toggles) == 50 and toggles[:4] == [True, False, True, False]
    be.close()


def test_heartbeat_period_must_cover_two_ticks(stub: StubLib) -> None:
    from puncture_rt.config.rig import Heartbeat

    with pytest.raises(HardwareError, match=r"heartbeat.timeout_s = 0.0001 s is under two loop periods"):
        NidaqBackend(_rig(heartbeat=Heartbeat(line="port1/line1", timeout_s=1e-4))).open()
    assert stub.tasks == {}


def test_enable_level_low_needs_an_external_pullup() -> None:
    from pydantic import ValidationError

    from puncture_rt.config.rig import Failsafe

    with pytest.raises(ValidationError, match="external pull-up"):
        Failsafe(line="port1/line0", enable_level="low")
    fs = Failsafe(line="port1/line0", enable_level="low", external_pullup=True)
    assert fs.enable_level == "low"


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
    assert s["fault"]["t_ns"] == 3030 * 100_000  # hardware time: wait 3000 is k = 2999 + 1 + 30 periods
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


def test_run_watchdog_expiry_is_a_watchdog_expired_fault_with_a_hint(stub: StubLib, tmp_path: Path) -> None:
    text = EXAMPLE.read_text().replace("# [nidaq.failsafe]\n# line", "[nidaq.failsafe]\nline").replace(
        "# enable_level", "enable_level").replace("# watchdog_timeout_s = 0.05", "watchdog_timeout_s = 0.001")
    rig_file = tmp_path / "fs.toml"
    rig_file.write_text(text)
    cfg = resolve(str(REPO / "configs" / "paper-cosine.toml"), rig_path=str(rig_file),
                  overrides=["telemetry.enabled=false"])
    assert cfg.rig.nidaq.failsafe is not None and cfg.rig.nidaq.failsafe.watchdog_timeout_s == 0.001
    stub.late(3000, 15)  # 1.5 ms: under the 20-deadline trip, past the 1 ms watchdog
    s = _run_run(cfg, tmp_path / "w.mcap", 1.0)
    assert s["final_state"] == "fault" and s["fault"]["check"] == "watchdog_expired"
    assert any("watchdog_timeout_s" in n for n in s["notes"])
    assert stub.lines[FS_LINE] is False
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
        ("port1/line0", "high", 0.05)


# ---------------------------------------------------------------- mutation tests
# Each applies one plausible bug to the backend and shows the checks above catch it (the
# review's suite missed the first, the second and a loader swap). A mutation that the
# checks did not catch would make its test fail.
def _first_edges(stub: StubLib, be: NidaqBackend) -> None:
    """The check of the start order: the safe value reaches the amplifier at the first AI edge."""
    be.open()
    assert be.wait_sample() is Status.OK
    assert stub.ao_log[:1] == [(1, AO, 0.0)], stub.ao_log


def test_start_order_check_passes_on_the_backend(stub: StubLib) -> None:
    be = NidaqBackend(load_rig(EXAMPLE))
    _first_edges(stub, be)
    be.close()


def test_mutation_ai_started_before_ao_is_caught(stub: StubLib, monkeypatch: pytest.MonkeyPatch) -> None:
    be = NidaqBackend(load_rig(EXAMPLE))
    orig_open = be.open

    class Started:  # a task whose start() is replaced (nidaqmx.Task has __slots__)
        def __init__(self, task: Any, start: Any) -> None:
            self._task, self.start = task, start

        def __getattr__(self, name: str) -> Any:
            return getattr(self._task, name)

    def open_then_swap() -> None:
        orig_open()
        ai, ao = be._ai, be._ao
        be._ao = Started(ao, lambda: (ai.start(), ao.start()))  # called first: starts AI, then AO
        be._ai = Started(ai, lambda: None)

    monkeypatch.setattr(be, "open", open_then_swap)
    with pytest.raises(AssertionError):
        _first_edges(stub, be)  # the AO missed the edge that passed while it started
    be.close()


def test_mutation_is_late_ignored_is_caught(stub: StubLib, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(C.ClockWait, "is_late", property(lambda self: False))
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    with pytest.raises(AssertionError):
        _check_missed_clocks(stub, be)  # the one-edge miss only isLate reports goes uncounted
    be.close()


def test_mutation_watchdog_never_reset_is_caught(stub: StubLib, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(C.WatchdogReset, "__call__", lambda self: 0)  # "reset" without calling DAQmx
    be = NidaqBackend(_failsafe_rig(timeout_s=0.05))
    be.open()
    with pytest.raises(AssertionError):
        _check_failsafe_holds(stub, be)
    be.close()


@pytest.mark.parametrize("wrong", ["cdll", "float_timeout", "int_is_late"])
def test_mutation_wrong_wait_prototype_is_caught(stub: StubLib, monkeypatch: pytest.MonkeyPatch, wrong: str) -> None:
    from nidaqmx._lib import c_bool32, lib_importer

    orig_init = C.ClockWait.__init__

    def mutated(self: C.ClockWait, task: Any, timeout_s: float) -> None:
        orig_init(self, task, timeout_s)
        fn = lib_importer.cdll.DAQmxWaitForNextSampleClock if wrong == "cdll" else self._fn
        types = [lib_importer.task_handle, ctypes.c_double, ctypes.POINTER(c_bool32)]
        if wrong == "float_timeout":
            types[1] = ctypes.c_float
        if wrong == "int_is_late":
            types[2] = ctypes.POINTER(ctypes.c_int32)
            self._late = ctypes.c_int32()
            self._late_p = ctypes.pointer(self._late)
        fn.argtypes = types
        self._fn = fn

    monkeypatch.setattr(C.ClockWait, "__init__", mutated)
    be = NidaqBackend(load_rig(EXAMPLE))
    with pytest.raises(AssertionError):
        _first_edges(stub, be)
    assert stub.violations and "DAQmxWaitForNextSampleClock" in stub.violations[0]
    stub.violations.clear()
    be.close()


# ---------------------------------------------------------------- per-family validation
def test_pseudo_differential_is_refused_on_an_x_series_device(stub: StubLib) -> None:
    rig = load_rig(EXAMPLE)
    from puncture_rt.config.rig import TerminalConfig

    rig = rig.model_copy(update={"channels": rig.channels.model_copy(
        update={"ai_terminal": TerminalConfig.PSEUDO_DIFFERENTIAL})})
    with pytest.raises(DaqError) as err:
        NidaqBackend(rig).open()
    msg = str(err.value)
    assert "pseudo_differential" in msg and "PCIe-6321" in msg and "channel Dev1/ai0" in msg and "\n" not in msg
    assert stub.tasks == {}


def test_ranges_beyond_the_device_are_refused(stub: StubLib) -> None:
    rig = load_rig(EXAMPLE)
    rig = rig.model_copy(update={"channels": rig.channels.model_copy(update={"ai_range_V": 20.0})})
    with pytest.raises(DaqError, match=r"channels.ai_range_V = ±20 V exceeds PCIe-6321's largest AI range ±10 V"):
        NidaqBackend(rig).open()


def test_daqmx_itself_refuses_a_command_past_the_amplifier(stub: StubLib) -> None:
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    be.wait_sample()
    assert be.write(10.0) is Status.OK  # 150 V at the piezo: the amplifier's top
    assert be.write(10.5) is Status.ERROR and be.last_error.error_code == -200561  # type: ignore[union-attr]
    assert be.write(-2.0) is Status.ERROR  # -30 V: below the amplifier's -20 V
    be.close()


def test_late_warning_filter_lives_only_while_open(stub: StubLib) -> None:
    import warnings

    n0 = len(warnings.filters)
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    assert len(warnings.filters) == n0 + 1
    be.close()
    assert len(warnings.filters) == n0


def test_switch_interval_is_one_period_while_running(stub: StubLib) -> None:
    saved = sys.getswitchinterval()
    be = NidaqBackend(load_rig(EXAMPLE))
    be.open()
    assert be.activate() is Status.OK
    assert sys.getswitchinterval() == pytest.approx(1e-4)
    assert be.deactivate() is Status.OK
    assert sys.getswitchinterval() == saved
    be.close()


def test_rig_file_refuses_a_low_enable_without_pullup_and_shared_lines(tmp_path: Path) -> None:
    from puncture_rt.core.errors import ConfigError

    base = EXAMPLE.read_text().replace("# [nidaq.failsafe]\n# line", "[nidaq.failsafe]\nline").replace(
        "# watchdog_timeout_s = 0.05", "watchdog_timeout_s = 0.05")
    for text, words in ((base.replace('# enable_level = "high"', 'enable_level = "low"'), "external_pullup"),
                        (base.replace("# [nidaq.heartbeat]\n# line = \"port1/line1\"",
                                      "[nidaq.heartbeat]\nline = \"port1/line0\""), "same line")):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_rig(bad)
        assert words in str(err.value) and str(bad) in str(err.value) and err.value.exit_code == 2
        assert "\n" not in str(err.value)

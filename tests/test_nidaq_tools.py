"""``daq list`` and ``hw check`` over the DAQmx stub (tests/nidaq_stub.py); the real card is untested.

``hw check`` runs the rig's tasks as ``run`` does at the safe output and prints a pass/fail
table: these tests make each check fail on purpose (a moved offset, noise, a missed clock,
no fail-safe, a watchdog that does not expire) and pass on a healthy stub.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

nidaqmx = pytest.importorskip("nidaqmx")

from nidaq_stub import StubDevice, StubLib, installed  # noqa: E402

from puncture_rt.cli.main import app  # noqa: E402
from puncture_rt.config.loading import load_rig  # noqa: E402
from puncture_rt.config.rig import Failsafe, Heartbeat, RigConfig  # noqa: E402
from puncture_rt.hal import nidaq as nidaq_mod  # noqa: E402
from puncture_rt.hal.nidaq_tools import HwCheckResult, hw_check, list_devices  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "hal" / "nidaq-example.toml"
FS_LINE = "Dev1/port1/line0"


@pytest.fixture
def stub(monkeypatch: pytest.MonkeyPatch) -> Iterator[StubLib]:
    lib = StubLib([StubDevice(), StubDevice(name="Dev2", product_type="USB-6361", category=14646, hwtsp=False,
                                            serial=0xBEEF, simulated=True)])
    monkeypatch.setattr(nidaq_mod, "host_clock_ns", lib.clock_ns)
    with installed(lib):
        yield lib
    assert lib.violations == [], lib.violations


def _guarded_rig() -> RigConfig:
    rig = load_rig(EXAMPLE)
    return rig.model_copy(update={"nidaq": rig.nidaq.model_copy(update={
        "failsafe": Failsafe(line="port1/line0", watchdog_timeout_s=0.005),
        "heartbeat": Heartbeat(line="port1/line1", timeout_s=0.001)})})


def _check(stub: StubLib, rig: RigConfig, **kw: Any) -> HwCheckResult:
    return hw_check(rig, duration_s=0.1, clock_ns=stub.clock_ns, sleep=stub.advance, **kw)


def _status(res: HwCheckResult) -> dict[str, str]:
    return {r.check: r.status for r in res.rows}


def test_daq_list(stub: StubLib) -> None:
    devs = {d.name: d for d in list_devices()}
    assert set(devs) == {"Dev1", "Dev2"}
    d1, d2 = devs["Dev1"], devs["Dev2"]
    assert (d1.product_type, d1.category, d1.hwtsp, d1.simulated) == ("PCIe-6321", "X Series DAQ", True, False)
    assert len(d1.ai) == 16 and d1.ai[0] == "Dev1/ai0" and len(d1.ao) == 2 and "Dev1/port1/line0" in d1.do_lines
    assert d1.serial == "1A2B3C4"
    assert (d2.hwtsp_ai, d2.hwtsp_ao, d2.simulated, d2.serial) == (False, False, True, "BEEF")


def test_daq_list_cli_json_and_table(stub: StubLib) -> None:
    res = CliRunner().invoke(app, ["daq", "list", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)
    assert [r["name"] for r in rows] == ["Dev1", "Dev2"] and rows[0]["hwtsp"] is True and rows[1]["hwtsp"] is False
    res = CliRunner().invoke(app, ["daq", "list"])
    assert res.exit_code == 0 and "PCIe-6321" in res.output and "USB-6361" in res.output


def test_daq_list_without_driver_is_exit_3() -> None:
    res = CliRunner().invoke(app, ["daq", "list"])
    if res.exit_code == 0:  # pragma: no cover - a machine with the NI driver
        pytest.skip("the NI-DAQmx driver is installed")
    assert res.exit_code == 3 and "driver is not installed" in res.output
    assert len(res.output.strip().splitlines()) == 1


def test_hw_check_passes_on_a_healthy_guarded_rig(stub: StubLib) -> None:
    res = _check(stub, _guarded_rig())
    st = _status(res)
    assert res.passed, res.rows
    assert st["DAQmx watchdog expires and inhibits"] == "pass" and st["heartbeat line toggles every tick"] == "pass"
    assert st["AO loopback"] == "skip"
    assert stub.lines[FS_LINE] is False and stub.ao["Dev1/ao0"] == 0.0 and stub.tasks == {}
    assert all(v == 0.0 for _, ch, v in stub.ao_log if ch == "Dev1/ao0")  # only the safe output, ever


def test_hw_check_fails_without_failsafe_and_heartbeat(stub: StubLib) -> None:
    res = _check(stub, load_rig(EXAMPLE))
    st = _status(res)
    assert not res.passed
    assert st["fail-safe line + DAQmx watchdog"] == "fail" and st["heartbeat line"] == "fail"


def test_hw_check_finds_a_moved_offset_noise_and_the_rail(stub: StubLib) -> None:
    def ai(ch: str, edge: int, ao: dict[str, float]) -> float:
        if ch.endswith("ai0"):
            return 1.5  # AE081: 300 µN off its zero (200 µN/V)
        return 0.2 * (-1) ** edge + (9.95 if edge == 500 else 0.0)  # LK-H022: 200 mV RMS, one rail hit

    stub.ai_fn = ai
    st = _status(_check(stub, _guarded_rig()))
    assert st["force (AE081) offset"] == "fail" and st["force (AE081) noise"] == "pass"
    assert st["position (LK-H022) noise"] == "fail" and st["position (LK-H022) not at the rail"] == "fail"
    assert st["position (LK-H022) offset"] == "pass"


def test_hw_check_counts_missed_clocks_and_the_alarm(stub: StubLib) -> None:
    stub.late(300, 5)
    stub.di["Dev1/port0/line0"] = True
    st = _status(_check(stub, _guarded_rig()))
    assert st["missed clocks"] == "fail" and st["LK-H022 alarm line"] == "fail"


def test_hw_check_fails_when_the_watchdog_does_not_expire(stub: StubLib, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(nidaqmx.system.WatchdogTask, "expired", property(lambda self: False))
    st = _status(_check(stub, _guarded_rig()))
    assert st["DAQmx watchdog expires and inhibits"] == "fail"


def test_hw_check_loopback(stub: StubLib) -> None:
    stub.ai_fn = lambda ch, edge, ao: ao.get("Dev1/ao0", 5.0) if ch.endswith("ai7") else 0.0
    st = _status(_check(stub, _guarded_rig(), loopback_ai="ai7"))
    assert st["AO loopback"] == "pass"
    stub.ai_fn = lambda ch, edge, ao: 0.5 if ch.endswith("ai7") else 0.0  # AO not reaching the AI
    assert _status(_check(stub, _guarded_rig(), loopback_ai="ai7"))["AO loopback"] == "fail"


def test_hw_check_cli_table_json_and_exit_codes(stub: StubLib, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    import puncture_rt.hal.nidaq_tools as tools

    real = tools.hw_check
    monkeypatch.setattr(tools, "hw_check", lambda rig, **kw: real(rig, clock_ns=stub.clock_ns, sleep=stub.advance,
                                                                  **kw))
    res = CliRunner().invoke(app, ["hw", "check", str(EXAMPLE), "--duration", "0.05"])
    assert res.exit_code == 4, res.output  # no fail-safe configured: not ready
    assert "FAIL" in res.output and "NOT ready" in res.output
    res = CliRunner().invoke(app, ["hw", "check", str(EXAMPLE), "--duration", "0.05", "--json"])
    assert res.exit_code == 4 and json.loads(res.output)["passed"] is False
    res = CliRunner().invoke(app, ["hw", "check", str(REPO / "hal" / "sim.toml")])
    assert res.exit_code == 2 and "hardware rig" in res.output


@pytest.mark.hardware
@pytest.mark.skipif("PUNCTURE_RT_NI_DEVICE" not in __import__("os").environ,
                    reason="set PUNCTURE_RT_NI_DEVICE to a device wired as hal/nidaq-example.toml")
def test_hw_check_on_a_real_card() -> None:  # pragma: no cover - needs the driver and a card
    import os

    rig = load_rig(EXAMPLE)
    rig = rig.model_copy(update={"channels": rig.channels.model_copy(update={"device": os.environ[
        "PUNCTURE_RT_NI_DEVICE"]})})
    res = hw_check(rig, duration_s=1.0)
    assert {r.check for r in res.rows} >= {"missed clocks", "sample clock rate"}
    assert _status(res)["missed clocks"] == "pass"

"""No hardware rig in a lockstep command: one line naming the rig file, exit 2, no DAQmx call.

Lockstep has no real-time pacing; over the DAQmx stub a lockstep sweep once made thousands
of AO writes as fast as the host could. Every lockstep path goes through
:func:`~puncture_rt.run.clocks.lockstep.simulate`, which refuses a hardware rig, and the
commands refuse it before any work (a sweep before its workers start).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config.loading import resolve
from puncture_rt.core.errors import ConfigError
from puncture_rt.run.clocks.lockstep import simulate

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "configs" / "paper-cosine.toml"
NI_RIG = ROOT / "hal" / "nidaq-example.toml"


@pytest.fixture
def daqmx() -> Iterator[object]:
    """The DAQmx stub under nidaqmx (when installed): a refused command must make no DAQmx call."""
    pytest.importorskip("nidaqmx")
    from nidaq_stub import StubLib, installed

    lib = StubLib()
    with installed(lib):
        yield lib
    assert lib.calls == [], lib.calls[:5]


def _one_line_exit_2(args: list[str]) -> str:
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in res.output, res.output
    assert "backend" in lines[0] and "'nidaq'" in lines[0] and "lockstep" in lines[0]
    assert str(NI_RIG) in lines[0] or "nidaq-example.toml" in lines[0]
    return lines[0]


def test_simulate_library_refuses_a_hardware_rig(daqmx: object) -> None:
    cfg = resolve(str(RUN), rig_path=str(NI_RIG))
    with pytest.raises(ConfigError, match=r"simulate runs lockstep and needs the 'sim' backend, got 'nidaq'"):
        simulate(cfg, duration_s=0.01)


def test_simulate_command_refuses(daqmx: object, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    _one_line_exit_2(["simulate", str(RUN), "--rig", str(NI_RIG), "--out", str(tmp_path / "x.mcap")])
    assert list(tmp_path.iterdir()) == []


def test_sweep_refuses_before_any_worker(daqmx: object, tmp_path: Path) -> None:
    spec = tmp_path / "hw.toml"
    spec.write_text(f'run = "{RUN}"\nrig = "{NI_RIG}"\nduration_s = 0.05\nseeds = [0]\n'
                    '[params."gains.rho"]\nvalues = [0.5, 1.0]\n')
    line = _one_line_exit_2(["sweep", str(spec), "--workers", "1", "--out", str(tmp_path / "r.csv")])
    assert line.count("sweep runs lockstep") == 1
    assert not (tmp_path / "r.csv").exists()


def test_resimulate_on_a_hardware_rig_refuses(daqmx: object, tmp_path: Path) -> None:
    rec = tmp_path / "sim.mcap"
    simulate(resolve(str(RUN)), duration_s=0.02, out_path=rec)
    line = _one_line_exit_2(["replay", "resimulate", str(rec), "--rig", str(NI_RIG)])
    assert "replay resimulate runs lockstep" in line and "--rig" in line


def test_lockstep_tuner_refuses_a_hardware_rig_table() -> None:
    from puncture_rt.apps.sweep.runner import LocalRunner
    from puncture_rt.apps.tuning.evaluate import SimEvaluator

    hw = resolve(str(RUN), rig_path=str(NI_RIG))
    with pytest.raises(ConfigError, match=r"tune runs lockstep"):
        SimEvaluator(run=hw.run.model_dump(mode="json"), rigs=[(str(NI_RIG), hw.rig.model_dump(mode="json"))],
                     seeds=[0], controller="artdic", duration_s=0.05, runner=LocalRunner(workers=1))


def test_identify_on_a_hardware_rig_is_paced_by_the_daq_clock(monkeypatch: pytest.MonkeyPatch) -> None:
    """``identify`` is lockstep only on the simulated rig: on a DAQ it waits on the sample clock every tick."""
    pytest.importorskip("nidaqmx")
    from nidaq_stub import StubLib, installed

    from puncture_rt.apps.tuning.identify import IdentificationError, identify
    from puncture_rt.hal import nidaq as nidaq_mod

    lib = StubLib()
    monkeypatch.setattr(nidaq_mod, "host_clock_ns", lib.clock_ns)
    cfg = resolve(str(RUN), rig_path=str(NI_RIG))
    with installed(lib), pytest.raises(IdentificationError):  # the stub's sensors read 0 V: nothing to fit
        identify(cfg)
    waits = lib.calls.count("DAQmxWaitForNextSampleClock")
    writes = lib.calls.count("DAQmxWriteAnalogScalarF64")
    assert waits > 1000 and writes <= waits + 5  # one AO write per clock edge at most (+ safe writes at close)
    assert lib.violations == []

"""``replay resimulate``: same config and seed → the same samples; other controllers and gains side by side."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.replay.resim import resimulate

ROOT = Path(__file__).resolve().parents[1]
COSINE = str(ROOT / "configs" / "paper-cosine.toml")


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("resim") / "sim.mcap"
    r = CliRunner().invoke(app, ["simulate", COSINE, "-c", "aretdic_i", "--duration", "0.4", "--seed", "2",
                                 "-o", str(out)])
    assert r.exit_code == 0, r.output
    return out


def test_unchanged_config_reproduces_every_sample(recording: Path) -> None:
    res = resimulate(recording)
    assert res.clock == "lockstep" and res.changes == []
    assert res.identical and np.array_equal(res.samples, res.recorded)
    assert res.resimulated["overall"] == res.original["overall"]


@pytest.mark.parametrize("controller", [ControllerName.ARTDIC, ControllerName.ARETDIC_NOZDOT])
def test_other_controller_differs_and_keeps_the_seed_and_length(recording: Path, controller: ControllerName) -> None:
    res = resimulate(recording, controller=controller)
    assert not res.identical and res.resimulated["controller"] == controller.value
    n = res.original["overall"]["samples"]
    assert res.resimulated["overall"]["samples"] == n
    assert np.array_equal(res.samples["f_ref_un"][:n], res.recorded["f_ref_un"][:n])


def test_cli_side_by_side_plot_and_json(recording: Path, tmp_path: Path) -> None:
    png = tmp_path / "both.png"
    out = tmp_path / "resim.mcap"
    r = CliRunner().invoke(app, ["replay", "resimulate", str(recording), "--set", "gains.M_tilde=5e-7",
                                 "--plot", str(png), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "recorded: aretdic_i" in r.stdout and "gains.M_tilde=5e-7" in r.stdout
    assert png.stat().st_size > 10_000 and out.exists()
    r = CliRunner().invoke(app, ["replay", "resimulate", str(out), "--json"])   # a re-simulation re-simulates too
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["identical"] is True


@pytest.mark.parametrize("args", [["--controller", "nope"], ["--set", "gains.rho=2"]])
def test_bad_input_is_exit_2(recording: Path, args: list[str]) -> None:
    r = CliRunner().invoke(app, ["replay", "resimulate", str(recording), *args])
    assert r.exit_code == 2, r.output


def test_run_recording_replays_on_its_tick_times(tmp_path: Path, tolerant_rig: Path) -> None:
    out = tmp_path / "run.mcap"
    sets = [a for s in ["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES] for a in ("--set", s)]
    proc = subprocess.run([sys.executable, "-m", "puncture_rt.cli.main", "run", COSINE, "--rig", str(tolerant_rig),
                           "-c", "artdic", "--duration", "0.3", "--no-rt", "-o", str(out), *sets],
                          cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT / "src")},
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    res = resimulate(out)
    assert res.clock == "recorded ticks"
    n = min(len(res.samples), len(res.recorded))
    assert n > 0.9 * len(res.recorded)
    assert np.array_equal(res.samples["t_ns"][:n], res.recorded["t_ns"][:n])
    assert np.array_equal(res.samples["state"][:n], res.recorded["state"][:n])
    assert np.allclose(res.samples["f_un"][:n], res.recorded["f_un"][:n], atol=1e-9)

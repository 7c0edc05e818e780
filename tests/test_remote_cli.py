"""`run` as a user starts it, then `rigs`, `echo`, `hz` and `cmd` against it from the same host."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from _net import free_port
from puncture_rt.cli.main import app
from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.telemetry import registry as REG

REPO = Path(__file__).resolve().parents[1]


def _zenoh_file(tmp: Path, port: int) -> Path:
    p = tmp / "rig.json5"
    p.write_text(json.dumps({"mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                             "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
    return p


@pytest.fixture()
def live_rig(tmp_path: Path, tolerant_rig: Path, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """A real `puncture-rt run` (subprocess) publishing as rig `clirig` on a free loopback port."""
    monkeypatch.setenv("PUNCTURE_RT_REGISTRY", str(tmp_path / "registry"))
    port = free_port()
    sets = [a for o in ("telemetry.enabled=true", "telemetry.rig_name=clirig", *SUPERVISOR_OFF_OVERRIDES)
            for a in ("--set", o)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "puncture_rt.cli.main", "run", str(REPO / "configs" / "paper-cosine.toml"),
         "--rig", str(tolerant_rig), "--duration", "30", "--no-rt", "--out", str(tmp_path / "live.mcap"),
         "--zenoh-config", str(_zenoh_file(tmp_path, port)), *sets],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    deadline = time.monotonic() + 90
    while not REG.verified("clirig") and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    assert REG.verified("clirig"), proc.poll()
    yield proc, port
    if proc.poll() is None:
        proc.terminate()
    proc.communicate(timeout=60)


def test_rigs_echo_hz_and_a_refused_cmd_against_a_live_run(live_rig) -> None:  # type: ignore[no-untyped-def]
    proc, port = live_rig
    runner = CliRunner()
    r = runner.invoke(app, ["rigs", "--json"])
    assert r.exit_code == 0, r.output
    rigs = json.loads(r.stdout)
    assert [x["rig"] for x in rigs] == ["clirig"]
    assert rigs[0]["endpoints"] == [f"tcp/127.0.0.1:{port}"] and rigs[0]["source"] == "run"
    assert rigs[0]["state"] in ("armed", "running") and rigs[0]["controller"] and rigs[0]["since"]
    r = runner.invoke(app, ["rigs"])
    assert r.exit_code == 0 and "clirig" in r.stdout and f"127.0.0.1:{port}" in r.stdout

    r = runner.invoke(app, ["echo", "events", "--rig", "clirig", "--duration", "1"])
    assert r.exit_code == 0, r.output
    events = [json.loads(x) for x in r.stdout.splitlines()]
    assert events and all(e["type"] == "event" for e in events)
    assert events[0]["kind"] == "transition" and events[0]["event_seq"] == 1  # from the first, via the history
    r = runner.invoke(app, ["echo", "status", "--rig", "clirig", "--duration", "1"])
    assert r.exit_code == 0 and {json.loads(x)["type"] for x in r.stdout.splitlines()} == {"status"}
    r = runner.invoke(app, ["echo", "nope", "--rig", "clirig"])
    assert r.exit_code == 2 and "nope" in r.output

    r = runner.invoke(app, ["hz", "--rig", "clirig", "--duration", "2", "--json"])
    assert r.exit_code == 0, r.output
    rates = {x["topic"]: x for x in json.loads(r.stdout)}
    assert rates["samples"]["samples_hz"] > 100 and rates["samples"]["rate_hz"] > 1 and rates["status"]["messages"] >= 2

    r = runner.invoke(app, ["cmd", "start", "--rig", "clirig", "--timeout", "5"])
    assert r.exit_code == 1
    assert "refused" in r.output and "disabled" in r.output  # commands are off in this run
    r = runner.invoke(app, ["cmd", "start", "--rig", "clirig", "--timeout", "5", "--json"])
    res = json.loads(r.stdout)
    assert res["outcome"] == "refused" and res["matched"] and "disabled" in res["reason"]
    r = runner.invoke(app, ["cmd", "arm", "--rig", "nosuch", "--timeout", "0.5"])
    assert r.exit_code == 1 and "no rig 'nosuch'" in r.output

    proc.terminate()
    _out, err = proc.communicate(timeout=60)
    assert f"rig clirig on tcp/127.0.0.1:{port}" in " ".join(err.split()), err


def test_run_help_names_real_commands() -> None:
    r = CliRunner().invoke(app, ["run", "--help"])
    text = " ".join(r.output.split())
    assert r.exit_code == 0 and "puncture-rt telemetry" not in text and "cmd start" in text, text
    for sub in (["cmd", "--help"], ["rigs", "--help"], ["echo", "--help"], ["hz", "--help"]):
        assert CliRunner().invoke(app, sub).exit_code == 0, sub

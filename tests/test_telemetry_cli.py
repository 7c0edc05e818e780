"""The operator's commands as a user runs them: replay publish → a subscriber, stop, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from _hang import HANG_S
from _net import free_port
from puncture_rt.cli.main import app
from puncture_rt.config.loading import resolve
from puncture_rt.run.clocks.lockstep import simulate
from puncture_rt.telemetry.session import open_session
from puncture_rt.telemetry.subscriber import TelemetrySubscriber

REPO = Path(__file__).resolve().parents[1]



def _zenoh_file(tmp: Path, name: str, *, listen: int | None = None, connect: int | None = None) -> Path:
    cfg: dict[str, object] = {"mode": "peer", "scouting": {"multicast": {"enabled": False},
                                                          "gossip": {"enabled": False}}}
    cfg["listen"] = {"endpoints": [f"tcp/127.0.0.1:{listen}"] if listen else []}
    if connect:
        cfg["connect"] = {"endpoints": [f"tcp/127.0.0.1:{connect}"]}
    p = tmp / name
    p.write_text(json.dumps(cfg))  # JSON is JSON5
    return p


def test_replay_publish_cli_reaches_a_subscriber(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    res = simulate(resolve(None), duration_s=0.3, out_path=rec)
    port = free_port()
    sub_session = open_session(_zenoh_file(tmp_path, "sub.json5", listen=port))
    try:
        with TelemetrySubscriber(sub_session, "sim", collect=True) as sub:
            proc = subprocess.run(
                [sys.executable, "-m", "puncture_rt.cli.main", "replay", "publish", str(rec), "--speed", "20",
                 "--zenoh-config", str(_zenoh_file(tmp_path, "pub.json5", connect=port)), "--json"],
                capture_output=True, text=True, timeout=5 * HANG_S)  # a loaded host starts it slowly
            assert proc.returncode == 0, proc.stderr
            n = len(res.samples)
            assert sub.wait_for(lambda s: s.samples_received >= n, timeout=HANG_S), sub.snapshot()
            got = sub.records()
    finally:
        sub_session.close()
    assert np.array_equal(got["seq"], res.samples["seq"])
    assert got.tobytes() == res.samples.tobytes()


def test_stop_with_no_rig_listening_says_so(tmp_path: Path) -> None:
    cfg = _zenoh_file(tmp_path, "lonely.json5", listen=free_port())
    r = CliRunner().invoke(app, ["stop", "--rig", "nosuchrig", "--zenoh-config", str(cfg), "--timeout", "0.5"])
    assert r.exit_code == 1
    assert "no rig 'nosuchrig' is listening" in r.output


@pytest.mark.parametrize("args,needle", [
    (["stop", "--rig", "bad name!"], "bad name!"),
    (["monitor", "--duration", "0"], "--duration"),
    (["monitor", "--zenoh-config", "/nope.json5"], "/nope.json5"),
    (["replay", "publish", "nope.mcap"], "nope.mcap"),
])
def test_operator_commands_bad_input_exit_2(args: list[str], needle: str) -> None:
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    assert needle in r.output and "Traceback" not in r.output

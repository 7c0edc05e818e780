"""`security init` end to end: a real run over TLS with authentication and access control; the
operator's commands are carried out, the viewer watches (history included) and its command is dropped."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import zenoh
from typer.testing import CliRunner

from _net import free_port
from puncture_rt.cli.main import app
from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.telemetry.security import access_control, init_security
from puncture_rt.telemetry.session import check_command_config, load_config, open_session
from puncture_rt.telemetry.subscriber import TelemetrySubscriber

REPO = Path(__file__).resolve().parents[1]


def test_security_init_refuses_a_used_directory(tmp_path: Path) -> None:
    (tmp_path / "keep.txt").write_text("mine")
    r = CliRunner().invoke(app, ["security", "init", str(tmp_path)])
    assert r.exit_code == 2 and "not empty" in r.output and (tmp_path / "keep.txt").read_text() == "mine"


def test_the_acl_example_is_the_one_security_init_writes() -> None:
    example = load_config(REPO / "configs" / "zenoh-acl-example.json5", role="service")
    assert json.loads(example.get_json("access_control")) == json.loads(
        load_config(overrides={"access_control": access_control()}, role="service").get_json("access_control"))


def test_operator_and_viewer_over_tls_with_auth_the_viewers_command_is_dropped(tmp_path: Path,
                                                                                 tolerant_rig: Path) -> None:
    sec = init_security(tmp_path / "sec", port=free_port())
    assert all(oct(f.stat().st_mode & 0o777) == "0o600" for f in sec.files if f.suffix in (".key", ".txt"))
    check_command_config(load_config(sec.rig_config, role="service"), source=sec.rig_config)
    sets = [a for o in ("telemetry.enabled=true", "telemetry.commands_enabled=true", "telemetry.rig_name=sec",
                        *SUPERVISOR_OFF_OVERRIDES) for a in ("--set", o)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "puncture_rt.cli.main", "run", str(REPO / "configs" / "paper-cosine.toml"),
         "--rig", str(tolerant_rig), "--duration", "30", "--no-rt", "--out", str(tmp_path / "sec.mcap"),
         "--zenoh-config", str(sec.rig_config), "--wait-for-start", "--cycles", "1", *sets],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    runner = CliRunner()
    op, view = (str(sec.client_configs[u]) for u in ("operator", "viewer"))
    viewer = open_session(view)
    try:
        with TelemetrySubscriber(viewer, "sec", keep_events=500) as watch:
            assert watch.wait_for(lambda s: (s.status or {}).get("state") == "armed" or proc.poll() is not None,
                                  120), (watch.snapshot(), proc.poll())
            assert proc.poll() is None, proc.communicate()
            r = runner.invoke(app, ["rigs", "--zenoh-config", view, "--json"])
            assert r.exit_code == 0, r.output
            assert [(x["rig"], x["state"]) for x in json.loads(r.stdout)] == [("sec", "armed")], r.stdout
            r = runner.invoke(app, ["cmd", "start", "--rig", "sec", "--zenoh-config", view, "--timeout", "3",
                                    "--json"])
            assert r.exit_code == 1 and json.loads(r.stdout)["outcome"] == "no_answer", r.output
            time.sleep(0.5)
            assert (watch.status or {}).get("state") == "armed"          # the viewer's start changed nothing
            r = runner.invoke(app, ["cmd", "start", "--rig", "sec", "--zenoh-config", op, "--timeout", "20"])
            assert r.exit_code == 0 and "start accepted by sec" in r.output, r.output
            assert watch.wait_for(lambda s: any(e.get("to") == "running" for e in s.events()), 60), watch.events()
            # while the rig runs: a session with a wrong password cannot open at all
            bad = json.loads(Path(view).read_text())
            bad["transport"]["auth"]["usrpwd"]["password"] = "wrong"
            bad["connect"]["timeout_ms"] = 1000
            bad["connect"]["exit_on_failure"] = True
            (tmp_path / "bad.json5").write_text(json.dumps(bad))
            try:
                s = zenoh.open(zenoh.Config.from_file(str(tmp_path / "bad.json5")))
            except zenoh.ZError:
                pass
            else:
                s.close()
                raise AssertionError("a wrong password opened a session")
            r = runner.invoke(app, ["cmd", "stop", "--rig", "sec", "--zenoh-config", op, "--timeout", "20"])
            assert r.exit_code == 0 and "stop accepted" in r.output, r.output
            proc.communicate(timeout=60)
            events = watch.events()
    finally:
        viewer.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0
    assert events[0]["event_seq"] == 1                                   # the viewer saw every event, from the first
    kinds = [e["kind"] for e in events]
    assert "command_accepted" in kinds and kinds.count("command_received") == 2  # only the operator's two

"""``puncture-rt run`` / ``latency-test`` end to end: signals, finalized files, JSON, --require-rt.

The commands are driven through ``python -m puncture_rt.cli.main`` (the same typer
functions the main CLI registers). No latency number is asserted.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.cli.main import app as _app
from puncture_rt.core.lifecycle import State
from puncture_rt.recording.reader import read_recording

REPO = Path(__file__).resolve().parents[1]
CONFIG = str(REPO / "configs" / "paper-cosine.toml")
QUIET = ["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES]



def _cmd(*args: str) -> list[str]:
    sets: list[str] = []
    for s in QUIET:
        sets += ["--set", s]
    return [sys.executable, "-m", "puncture_rt.cli.main", *args, *sets]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO / "src")}


def _wait_for_line(proc: subprocess.Popen[str], text: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    buf = ""
    assert proc.stderr is not None
    while time.monotonic() < deadline:
        r, _, _ = select.select([proc.stderr], [], [], 0.2)
        if r:
            line = proc.stderr.readline()
            buf += line
            if text in line:
                return buf
        if proc.poll() is not None:
            break
    raise AssertionError(f"no {text!r} on stderr: {buf}")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_run_gives_finalized_file(tmp_path: Path, tolerant_rig: Path, sig: signal.Signals) -> None:
    out = tmp_path / "sig.mcap"
    proc = subprocess.Popen(_cmd("run", CONFIG, "--rig", str(tolerant_rig), "--controller", "artdic",
                                 "--duration", "30", "--out", str(out), "--no-rt"),
                            cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        _wait_for_line(proc, "running at", 120)
        time.sleep(1.0)
        # Ctrl-C reaches the whole process group (loop and I/O process); SIGTERM only the loop.
        if sig is signal.SIGINT:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stderr
    rec = read_recording(out)
    assert rec.truncated is False
    summary = rec.metadata["summary"]
    assert summary["final_state"] == "finished"
    assert summary["stop_reason"] == sig.name
    assert summary["recording_complete"] is True
    s = rec.samples
    assert s["seq"].tolist() == list(range(len(s)))
    assert int(s["state"][-1]) == int(State.FINISHED) and s["u_v"][-1] == pytest.approx(0.0)
    kinds = [(e["detail"].get("from"), e["detail"].get("to")) for e in rec.events if e["kind"] == "transition"]
    assert ("running", "stopping") in kinds and ("stopping", "finished") in kinds
    assert "recorded to" in stdout


def test_default_out_under_runs_and_json(tmp_path: Path, tolerant_rig: Path) -> None:
    proc = subprocess.run(_cmd("run", CONFIG, "--rig", str(tolerant_rig), "--controller", "artdic",
                               "--duration", "0.3", "--json", "--no-rt"),
                          cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    files = list((tmp_path / "runs").glob("*.mcap"))
    assert len(files) == 1 and Path(summary["out"]).name == files[0].name
    assert summary["final_state"] == "finished" and summary["stop_reason"] == "scenario complete"
    for key in ("lateness_p50_us", "lateness_p99_us", "lateness_p999_us", "lateness_max_us", "missed_periods"):
        assert key in summary["timing"]
    assert {r["step"] for r in summary["rt_setup"]} == set()  # --no-rt
    assert read_recording(files[0]).truncated is False


def test_latency_test_json() -> None:
    proc = subprocess.run(_cmd_plain("latency-test", "--duration", "0.3", "--rate", "20000", "--json", "--no-rt"),
                          env=_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    res = json.loads(proc.stdout)
    assert res["rate_hz"] == 20000.0
    assert res["ticks"] + res["missed_periods"] >= 6000  # the last tick may follow a skip past the end
    for key in ("lateness_p50_us", "lateness_p99_us", "lateness_p999_us", "lateness_max_us"):
        assert key in res


def _cmd_plain(*args: str) -> list[str]:
    return [sys.executable, "-m", "puncture_rt.cli.main", *args]


def test_require_rt_refuses_when_a_step_is_refused(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    def refuse(*_a: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    out = tmp_path / "never.mcap"
    res = CliRunner().invoke(_app, ["run", CONFIG, "--require-rt", "--out", str(out),
                                            "--set", "telemetry.enabled=false"])
    assert res.exit_code == 3, res.output
    assert "sched_fifo" in res.output
    assert not out.exists()
    res = CliRunner().invoke(_app, ["latency-test", "--require-rt", "--duration", "0.1"])
    assert res.exit_code == 3


@pytest.mark.parametrize(("fault", "lost", "code"), [
    (False, None, 0), (True, None, 4), (False, "io_dead", 5), (True, "io_dead", 5), (True, "io_error", 5),
    (True, "recording_error", 5),
])
def test_a_lost_recording_is_exit_5_even_after_a_fault(fault: bool, lost: str | None, code: int) -> None:
    """A stopped I/O process while a loaded host made the rig fault first: 5, not 4, whichever came first."""
    from puncture_rt.cli.run_cmd import run_exit_code
    from puncture_rt.run.summary import FaultReport, RealtimeReport, RunSummary

    rt = RealtimeReport(rate_hz=10_000.0, overrun="tolerant", **({lost: "I/O process stopped responding"} if lost else {}))
    s = RunSummary(controller="aretdic", scenario="cosine", rig="sim", clock="fixed_rate",
                   final_state="fault" if fault else "done", realtime=rt,
                   fault=FaultReport(check="chatter", value=31.0, limit=10.0, t_ns=0, seq=0) if fault else None)
    assert run_exit_code(s) == code


def test_bad_rate_is_a_usage_error(tmp_path: Path) -> None:
    res = CliRunner().invoke(_app, ["run", CONFIG, "--rate", "-5", "--out", str(tmp_path / "x.mcap"),
                                            "--set", "telemetry.enabled=false"])
    assert res.exit_code == 2


def _io_child(pid: int) -> int:
    """The spawned I/O process among the children of ``pid``."""
    kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    for k in kids:
        cmd = Path(f"/proc/{k}/cmdline").read_bytes().replace(b"\0", b" ")
        if b"spawn_main" in cmd:
            return int(k)
    raise AssertionError(f"no I/O child among {kids}")


def test_sigterm_to_io_process_stops_the_run_in_order(tmp_path: Path, tolerant_rig: Path) -> None:
    out = tmp_path / "ioterm.mcap"
    proc = subprocess.Popen(_cmd("run", CONFIG, "--rig", str(tolerant_rig), "--controller", "artdic",
                                 "--duration", "30", "--out", str(out), "--no-rt", "--json"),
                            cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.5)
        os.kill(_io_child(proc.pid), signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["stop_reason"] == "SIGTERM (I/O process)"
    assert summary["final_state"] == "finished" and summary["recording_complete"] is True
    rec = read_recording(out)
    assert rec.truncated is False and len(rec.samples) == summary["ticks"]


def test_commands_enabled_without_access_control_refuses_to_start(tmp_path: Path) -> None:
    out = tmp_path / "cmd.mcap"
    res = CliRunner().invoke(_app, ["run", CONFIG, "--out", str(out), "--no-rt",
                                            "--set", "telemetry.commands_enabled=true"])
    assert res.exit_code == 2, res.output
    assert "access control" in res.output
    assert not out.exists()


def test_wait_for_start_needs_remote_commands(tmp_path: Path) -> None:
    res = CliRunner().invoke(_app, ["run", CONFIG, "--wait-for-start", "--no-rt", "--out", str(tmp_path / "w.mcap"),
                                    "--set", "telemetry.enabled=false"])
    assert res.exit_code == 2, res.output
    assert "wait_for_start" in res.output and "commands_enabled" in res.output
    assert "Traceback" not in res.output and not (tmp_path / "w.mcap").exists()


def test_wait_for_start_remote_operator_recovers_and_starts(tmp_path: Path, tolerant_rig: Path) -> None:
    """The service stays up ARMED, stays up latched in FAULT, and a remote recover + start run the scenario.

    (That START is refused while the fault is latched is tested in lockstep, in test_lifecycle.)
    """
    import multiprocessing as mp
    from typing import Any

    from _net import free_port
    from _remote_operator import SERVICE_ZENOH, Operator, outcome, send_until, service_overrides
    from puncture_rt.config.controller import ControllerName
    from puncture_rt.config.loading import resolve
    from puncture_rt.service.realtime import run

    port = free_port()
    # armed from t0; at 1 s a bad position reading trips the (armed) supervisor: FAULT, latched
    cfg = resolve(CONFIG, rig_path=tolerant_rig, overrides=[
        *QUIET, "telemetry.enabled=true", "telemetry.commands_enabled=true", "telemetry.rig_name=waitrig",
        # 200 periods: a host stall that skips them all trips the strict watchdog instead (a fault either way)
        "loop.watchdog=strict", 'faults=[{kind="position_nan", at_s=1.0, duration_s=0.02}]'])
    out = tmp_path / "wait.mcap"
    outcomes: list[tuple[str, str, str | None]] = []  # (command, answer, state)

    def script(sess: Any) -> None:
        # An operator who reads the rig's answers, each request with its own id (the rig's event
        # history answers a reused id with the old outcome). Recover is refused while armed, until
        # the fault has latched (when depends on the host's load); after an accepted recover, start.
        # A start refused in "fault": the recover landed inside the injected fault's 20 ms, the
        # reading was still bad and the armed supervisor tripped again: recover again. A start
        # refused in "running" or later: an earlier start's answer came after its wait (under load).
        want, unanswered = "recover", False
        for i in range(400):
            r = send_until(sess, "waitrig", want, lambda r: outcome(r) is not None, attempts=1,
                           request_id=f"{want}{i}", outcome_timeout=10.0)
            kind, state = (outcome(r), r.state) if r is not None else (None, None)
            if kind is not None:
                outcomes.append((want, kind, state))
            if want == "recover" and (kind == "command_accepted" or (unanswered and state == "armed")):
                time.sleep(0.5)  # past the fault's window before the start
                want = "start"
            elif want == "start" and (kind == "command_accepted" or state in ("running", "stopping", "finished")):
                return
            elif want == "start" and state == "fault":
                want = "recover"
            else:  # refused while armed before the fault, or no answer (a recover's may come late)
                unanswered = want == "recover" and kind is None
                time.sleep(0.25)

    from _cli import no_hang

    # the operator's fallback stop ends a service its script left waiting (the assertions then
    # fail with the outcomes); the hang guard is the last resort
    with Operator(port, out, script, stop_rig="waitrig") as op, no_hang(600):
        summary = run(cfg, controller=ControllerName("artdic"), duration_s=0.5, out_path=out, rt=False,
                      zenoh_config=str(SERVICE_ZENOH), zenoh_overrides=service_overrides(port),
                      wait_for_start=True)
    assert not op.stopped, outcomes
    assert not any(p.name == "puncture-rt-io" for p in mp.active_children())
    rec = read_recording(out)
    tr = [(e["detail"]["from"], e["detail"]["to"]) for e in rec.events if e["kind"] == "transition"]
    # recover is refused while armed and accepted once the fault latched (n recoveries: a recover
    # inside the fault's window trips it again); then the start is accepted
    n = tr.count(("fault", "armed"))
    assert n >= 1 and outcomes[0][0] == "recover", (tr, outcomes)
    assert summary.final_state == "finished" and summary.fault is None and summary.remote_commands == n + 1
    assert summary.stop_reason == "scenario complete"
    assert tr == [("configured", "armed"), *[("fault", "armed")] * n, ("armed", "running"), ("running", "stopping"),
                  ("stopping", "finished")]  # each trip itself is a "fault" event
    faults = [e["detail"]["check"] for e in rec.events if e["kind"] == "fault"]
    assert faults == ["position_nan"] * n, faults
    s = rec.samples
    running = s[s["state"] == int(State.RUNNING)]
    assert 0 < len(running) <= 5000 and int(s["state"][-1]) == int(State.FINISHED)

#!/usr/bin/env python3
"""Fault campaign: inject every fault, kill the processes at random times, fill the disk; print JSON.

Each trial runs the real CLI (``python -m puncture_rt.cli.main``) in a subprocess, then
checks what a user would check afterwards:

Every ``run`` has telemetry on (Zenoh listening on a free loopback port, multicast off) and
the run file's own supervisor and watchdog policy (``loop.watchdog = "auto"``: tolerant on
the simulated rig, trips on a stall of 1 s); nothing of the supervisor is relaxed for the
campaign. The kill, stop and disk-full trials, which try the plumbing, run ARTDIC
(:data:`PLUMBING_SETS`, the soak's law too) instead of the run file's ARETDIC: with ``--no-rt``
on a loaded host (49–70 % of the periods missed) ARETDIC, run with such gaps, chattered past
the 10 V check, or past the 1500 µN force limit with that check off, about 1 s in, which
ended the run before the kill and voided every retry of the trial; ARTDIC finished 8 of 8
such runs. What a
trial expects comes from outside the run: the exit codes of the CLI's contract, the run
file's ``supervisor.safe_voltage_V`` for the amplifier, the chunk bound of
:func:`~puncture_rt.service.io_process.max_samples_per_chunk` for the loss.

* ``fault-simulate:<kind>``, ``fault-run:<kind>``: every :class:`FaultKind`, injected at
  0.4 s (``late_tick`` as stalls of 1 s in a row, past the 1 s the default watchdog lets through). Handled
  when the run ends in ``fault`` with the expected supervisor check, the fault event
  carries a black box, the exit code is right (``simulate`` 0, a fault being its result;
  ``run`` 4), the recording opens with ``replay info``, its last sample has the amplifier
  at the safe voltage, written without a write error, the summary's ``output_v`` (the
  command the rig last applied) is that voltage, and (``run``) telemetry was up.
* ``kill-main``: SIGKILL of the ``run`` process at a random time. Handled when its I/O
  process exits by itself without a traceback, the recording opens with ``replay info``,
  every chunk of it reads, it is contiguous and closed with a summary that says
  ``loop_lost``, and no ``puncture_rt_`` shared-memory block of that run is left in
  /dev/shm (its exit code, −9, is the campaign's own SIGKILL and is not judged). The
  amplifier is not judged: the simulated plant dies with the process that owns the output
  (docs/reliability.md, "When the service dies: what holds the output"). Lost: samples
  the I/O process counted minus samples in the file (expected 0: it drains the ring
  before closing).
* ``kill-io``: SIGKILL of the I/O process at a random time. Handled when ``run`` exits 5,
  names the cause and the samples kept, leaves the amplifier at the safe voltage
  (``output_v``, ``output_safe``), the recording opens with ``replay info``, and the
  samples the I/O process had taken from the ring but not written are within the chunk
  bound. Lost: those samples. (What the loop emits after the I/O process died cannot be
  recorded by anyone; it is reported as ``unrecordable``, not as lost.)
* ``stop-io``: SIGSTOP of the I/O process. Handled when ``run`` exits 5 within 60 s
  (every join bounded) with the amplifier at the safe voltage, and the recording opens.
* ``disk-full:fsize`` (no root needed): ``run`` whose I/O process gets an RLIMIT_FSIZE of
  its file's size + 16 KiB once it runs (``prlimit``), so its file cannot grow further;
  ``disk-full:tmpfs`` (root only, for ``mount``): ``run`` recording into a 400 KiB tmpfs. Handled when it exits 5
  naming the cause ("File too large" / "No space left on device") and the samples kept,
  the amplifier is at the safe voltage, and the file opens with ``replay info`` holding
  exactly the samples said to be kept.
* ``zenoh-config:<missing|garbage>``: exit 2 with one line on stderr, no file written.

    .venv/bin/python scripts/crash_campaign.py --kills 20 --seed 1 --doc docs/reliability.md > campaign.json

The figures in docs/reliability.md come from this script (tried, handled, lost per trial kind);
``--from-json campaign.json --doc docs/reliability.md`` rewrites the table from a saved report.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "paper-cosine.toml"
#: Chunks small enough that a few seconds of run make many of them.
CHUNK_BYTES = 65536
#: --set values of every run: small chunks only; the supervisor and the watchdog policy are the run file's.
BASE_SETS = (f"recording.chunk_size_bytes={CHUNK_BYTES}",)
#: what ``run`` adds: telemetry on (the Zenoh config of :func:`zenoh_config`)
RUN_SETS = ("telemetry.enabled=true",)
#: what the kill, stop and disk-full trials add: a law that stays stable on a starved loop (the module's text)
PLUMBING_SETS = ("controller=artdic",)
#: the tmpfs's size in the disk-full trial, bytes
FSIZE_BYTES = 400 * 1024
#: room left to the recording under RLIMIT_FSIZE, bytes past its size when the limit is set (a
#: loaded host may record too few samples in the run to reach a fixed size)
FSIZE_ROOM_BYTES = 16 * 1024

#: kind -> (value, extra --set, supervisor checks that count as the right reaction)
FAULTS: dict[str, tuple[float, tuple[str, ...], tuple[str, ...]]] = {
    "force_nan": (0.0, (), ("force_nan",)),
    "position_nan": (0.0, (), ("position_nan",)),
    "force_stuck": (0.0, ("supervisor.stuck_samples=100",), ("force_stuck",)),
    "position_invalid": (0.0, (), ("position_invalid",)),
    "force_offset": (45000.0, ("supervisor.force_max_uN=40000",), ("force_limit", "force_out_of_range")),
    # stalls of 1 s (the most one late tick may take) in a row: what the default watchdog (tolerant on the
    # simulated rig: a stall of 1 s) trips on
    "late_tick": (1000.0, (), ("watchdog_missed_deadlines", "watchdog_success_rate")),
    "read_error": (0.0, (), ("hal_read_error",)),
    "write_error": (0.0, (), ("hal_write_error",)),
}
EXIT_FAULT = 4
#: longest a trial's command may take, s (a loaded, shared host runs a 1 s run for minutes)
TRIAL_TIMEOUT_S = 900
EXIT_RECORDING_LOST = 5
EXIT_USAGE = 2


@dataclass
class Trial:
    """One injected fault and what came of it."""

    scenario: str
    handled: bool = False
    rc: int | None = None
    expected_rc: int | None = None
    lost: int = 0
    bound: int | None = None
    unrecordable: int = 0
    kill_at_s: float | None = None
    wall_s: float = 0.0
    problems: list[str] = field(default_factory=list)
    detail: dict[str, Any] = field(default_factory=dict)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT / "src")}


def _cli(*args: str, sets: tuple[str, ...] = ()) -> list[str]:
    out = [sys.executable, "-m", "puncture_rt.cli.main", *args]
    for s in (*BASE_SETS, *sets):
        out += ["--set", s]
    return out


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def zenoh_config(work: Path, name: str) -> tuple[Path, int]:
    """A Zenoh config for one ``run``: listen on a free loopback port, no scouting (isolated)."""
    port = _free_port()
    p = work / f"{name}.zenoh.json5"
    p.write_text(json.dumps({"mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                             "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
    return p, port


def _run_cli(work: Path, name: str, *args: str, sets: tuple[str, ...] = ()) -> tuple[list[str], int]:
    """``run ARGS`` with telemetry on its own loopback port and the summary as JSON on stdout; and the port."""
    cfg, port = zenoh_config(work, name)
    return _cli("run", *args, "--no-rt", "--json", "--zenoh-config", str(cfg), sets=(*RUN_SETS, *sets)), port


def _summary(stdout: str, t: Trial) -> dict[str, Any]:
    """The run's ``--json`` summary, or {} with a problem noted."""
    try:
        out = json.loads(stdout)
    except ValueError:
        out = None
    if not isinstance(out, dict):
        t.problems.append(f"no JSON summary on stdout: {stdout.strip()[-200:]}")
        return {}
    return out


def _check_summary_output(summary: dict[str, Any], t: Trial) -> None:
    """The run says it left the amplifier at the run file's safe voltage: ``output_v`` and ``output_safe``."""
    want = safe_voltage_v()
    got = summary.get("output_v")
    t.detail["output_v"] = got
    if not isinstance(got, int | float) or abs(float(got) - want) > 1e-9:
        t.problems.append(f"amplifier left at {got} V, not the safe {want:g} V")
    if summary.get("output_safe") is not True:
        t.problems.append("output_safe is not true: the last write did not reach the safe voltage")


def _check_telemetry(summary: dict[str, Any], t: Trial) -> None:
    tel = summary.get("telemetry") or {}
    t.detail["telemetry_ok"] = tel.get("ok")
    if tel.get("ok") is not True:
        t.problems.append(f"telemetry was not up: {tel}")


def tolerant_rig(dest: Path) -> Path:
    """hal/sim.toml with sensor headroom, as the tests use it (a VM stall must not flag a reading invalid)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import tolerant_rig_text

    p = dest / "tolerant.toml"
    p.write_text(tolerant_rig_text())
    return p


def replay_info(path: Path) -> tuple[int, dict[str, Any] | None, str]:
    """``replay info --json`` of a file: (exit code, parsed JSON or None, stderr)."""
    try:
        p = subprocess.run([sys.executable, "-m", "puncture_rt.cli.main", "replay", "info", str(path), "--json"],
                           capture_output=True, text=True, env=_env(), timeout=TRIAL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return -1, None, f"replay info did not end within {TRIAL_TIMEOUT_S} s"
    try:
        res = json.loads(p.stdout) if p.returncode == 0 else None
    except ValueError:
        res = None
    return p.returncode, res, p.stderr


def _recording(path: Path, t: Trial) -> Any:
    """Open the file with ``replay info`` and read it; records problems on ``t``."""
    rc, info, err = replay_info(path)
    if rc != 0 or info is None:
        t.problems.append(f"replay info exit {rc}: {err.strip()[-300:]}")
        return None
    from puncture_rt.recording.reader import read_recording

    rec = read_recording(path)
    t.detail["samples_in_file"] = len(rec.samples)
    t.detail["truncated"] = rec.truncated
    if len(rec.samples):
        seq = rec.samples["seq"].astype("int64")
        if (seq[1:] - seq[:-1] != 1).any():
            t.problems.append("recording has seq gaps")
    return rec


def _traceback(text: str, t: Trial) -> None:
    if "Traceback" in text:
        t.problems.append("traceback on stderr: " + text[text.index("Traceback"):][:400])


# ---------------------------------------------------------------------------- injected faults
def fault_trial(command: str, kind: str, work: Path, rig: Path) -> Trial:
    """One fault kind through ``simulate`` or ``run``."""
    value, extra, checks = FAULTS[kind]
    t = Trial(scenario=f"fault-{command}:{kind}", expected_rc=0 if command == "simulate" else EXIT_FAULT)
    out = work / f"{command}-{kind}.mcap"
    # late_tick: every tick in 0.4–1.9 s stalls 1 s (the most one late tick may), so the stalls run
    # together past the 1 s that the default policy lets through on the simulated rig
    dur = 1.5 if kind == "late_tick" else 0.2
    fault = f'faults=[{{kind="{kind}", at_s=0.4, duration_s={dur}, value={value}}}]'
    args = (str(CONFIG), "--rig", str(rig), "--duration", "0.8" if kind != "late_tick" else "4",
            "--out", str(out))
    if command == "run":
        cmd, _ = _run_cli(work, f"fault-{kind}", *args, sets=(*extra, fault))
    else:
        cmd = _cli("simulate", *args, "--json", sets=(*extra, fault))
    t0 = time.monotonic()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=TRIAL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        t.problems.append(f"did not end within {TRIAL_TIMEOUT_S} s")
        return t
    t.wall_s = time.monotonic() - t0
    t.rc = p.returncode
    _traceback(p.stderr, t)
    summary = _summary(p.stdout, t)
    got = (summary.get("fault") or {}).get("check")
    t.detail.update(final_state=summary.get("final_state"), check=got)
    if summary.get("final_state") != "fault" or got not in checks:
        t.problems.append(f"expected a fault {checks}, got state {summary.get('final_state')} check {got}")
    if t.rc != t.expected_rc:
        t.problems.append(f"exit {t.rc}, expected {t.expected_rc}")
    if summary:
        _check_summary_output(summary, t)
        if command == "run":
            _check_telemetry(summary, t)
    rec = _recording(out, t)
    if rec is not None:
        faults = [e for e in rec.events if e.get("kind") == "fault"]
        if not faults:
            t.problems.append("no fault event in the recording")
        elif not (faults[0].get("detail") or {}).get("blackbox"):
            t.problems.append("fault event without black box")
        _check_safe_output(rec, t)
    t.handled = not t.problems
    return t


def safe_voltage_v() -> float:
    """The safe voltage the run file promises (``supervisor.safe_voltage_V``), V: the expected
    amplifier output after every reaction, read from the config, not from what the run did."""
    from puncture_rt.config.loading import resolve

    return float(resolve(CONFIG).run.supervisor.safe_voltage_V)


def _check_safe_output(rec: Any, t: Trial) -> None:
    """The recording ends with the amplifier at the safe voltage, and that last command was written.

    The last sample's ``u_v`` (the command written, after limits) must equal the run file's
    safe voltage, and its ``write_error`` flag must be clear: a command that could not be
    written leaves the amplifier wherever it was.
    """
    from puncture_rt.core.sample import FLAG_WRITE_ERROR

    if not len(rec.samples):
        t.problems.append("no samples: the output after the reaction cannot be checked")
        return
    last = rec.samples[-1]
    want = safe_voltage_v()
    t.detail["last_u_v"] = float(last["u_v"])
    t.detail["safe_voltage_v"] = want
    if not abs(float(last["u_v"]) - want) <= 1e-9:
        t.problems.append(f"output ends at {float(last['u_v']):.6g} V, not the safe {want:g} V")
    if int(last["flags"]) & FLAG_WRITE_ERROR:
        t.problems.append("the last command (the safe voltage) was not written: write_error")


# ---------------------------------------------------------------------------- process kills
def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _io_pid(pid: int) -> int | None:
    for c in _children(pid):
        line = _cmdline(c)
        if "spawn_main" in line and "resource_tracker" not in line:
            return c
    return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def _wait_running(port: int, proc: subprocess.Popen[str], timeout_s: float = TRIAL_TIMEOUT_S) -> bool:
    """Wait until the rig's telemetry says ``running`` (a status sent at once on the transition).

    The run's ``--json`` keeps stdout for the summary and prints no "running at" line, so the
    campaign learns the start as a remote operator would: from ``puncture/<rig>/status``.
    """
    import threading

    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 200}')
    running = threading.Event()

    def on_status(sample: Any) -> None:
        try:
            if json.loads(sample.payload.to_bytes()).get("state") == "running":
                running.set()
        except ValueError:
            pass

    session = zenoh.open(conf)
    try:
        sub = session.declare_subscriber("puncture/*/status", on_status)
        deadline = time.monotonic() + timeout_s
        while not running.wait(0.05):
            if proc.poll() is not None or time.monotonic() > deadline:
                break
        sub.undeclare()
    finally:
        session.close()
    return running.is_set()


def _start_run(work: Path, name: str, out: Path, rig: Path, duration: float,
               sets: tuple[str, ...] = ()) -> tuple[subprocess.Popen[str], float]:
    """A plumbing trial's ``run`` (:data:`PLUMBING_SETS`), returned once it reports running."""
    cmd, port = _run_cli(work, name, str(CONFIG), "--rig", str(rig), "--duration", str(duration), "--out", str(out),
                         sets=(*PLUMBING_SETS, *sets))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    if _wait_running(port, proc):
        return proc, time.monotonic()
    proc.kill()
    stdout, stderr = proc.communicate()
    raise RuntimeError(f"run did not report running over telemetry: {stderr[-500:]}")


def _ended(proc: subprocess.Popen[str], t: Trial) -> bool:
    """The run ended by itself before the kill (e.g. a host stall tripped the supervisor): a void trial."""
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        return False  # still running: the I/O process is really missing
    stdout, _ = proc.communicate()
    t.rc = proc.returncode
    try:
        summ = json.loads(stdout)
    except ValueError:
        summ = {}
    why = f"final state {summ.get('final_state')}, fault {(summ.get('fault') or {}).get('check')}"
    t.detail["void"] = f"the run ended before the kill (exit {proc.returncode}): {why}"
    return True


def _shm_of(pid: int) -> list[str]:
    try:
        return [n for n in os.listdir("/dev/shm") if n.startswith(f"puncture_rt_{pid}_")]
    except OSError:
        return []


def kill_main_trial(work: Path, rig: Path, rnd: random.Random, i: int) -> Trial:
    """SIGKILL the run process at a random time; its I/O process must close the file by itself."""
    from puncture_rt.service.io_process import max_samples_per_chunk

    # no expected exit code: the −9 is the campaign's own SIGKILL, so checking it could never fail;
    # what is judged is what the I/O process does after its parent is gone
    t = Trial(scenario="kill-main", expected_rc=None, bound=max_samples_per_chunk(CHUNK_BYTES))
    out = work / f"kill-main-{i}.mcap"
    proc, t_start = _start_run(work, f"kill-main-{i}", out, rig, 6.0)
    t.kill_at_s = round(rnd.uniform(0.05, 3.0), 3)
    time.sleep(max(0.0, t_start + t.kill_at_s - time.monotonic()))
    io = _io_pid(proc.pid)
    if io is None and _ended(proc, t):
        return t
    proc.kill()
    stdout, stderr = proc.communicate(timeout=30)
    t.rc = proc.returncode
    if io is None:
        t.problems.append("no I/O process found")
    else:
        deadline = time.monotonic() + 60
        while _alive(io) and time.monotonic() < deadline:
            time.sleep(0.05)
        if _alive(io):
            t.problems.append("I/O process still running 60 s after its parent died")
            os.kill(io, signal.SIGKILL)
    # the child inherited the pipes: read what it wrote after the parent died
    _traceback(stderr, t)
    left = _shm_of(proc.pid)
    if left:
        t.problems.append(f"shared memory left behind: {left}")
    rec = _recording(out, t)
    if rec is not None:
        if rec.problems:  # readable up to its last chunk: every chunk decodes
            t.problems.append(f"chunks that do not read: {'; '.join(str(x) for x in rec.problems)[:300]}")
        summ = rec.metadata.get("summary") or {}
        io_stats = summ.get("io") or {}
        if rec.truncated or not summ.get("loop_lost"):
            t.problems.append("file not closed by the I/O process with summary loop_lost")
        written = int(io_stats.get("samples_written", len(rec.samples)))
        t.lost = max(0, written - len(rec.samples))
        if t.bound is not None and t.lost > t.bound:
            t.problems.append(f"lost {t.lost} > bound {t.bound}")
    t.handled = not t.problems
    return t


def _io_or_give_up(proc: subprocess.Popen[str], t: Trial) -> int | None:
    """The run's I/O process; None when there is none (the run ended by itself, or it is killed and noted)."""
    io = _io_pid(proc.pid)
    if io is None and not _ended(proc, t):
        proc.kill()
        proc.communicate()
        t.problems.append("no I/O process found")
    return io


def kill_io_trial(work: Path, rig: Path, rnd: random.Random, i: int, *, stop: bool = False) -> Trial:
    """SIGKILL (or SIGSTOP) the I/O process at a random time; run must stop, exit 5 and say what it kept."""
    from puncture_rt.service.io_process import max_samples_per_chunk

    t = Trial(scenario="stop-io" if stop else "kill-io", expected_rc=EXIT_RECORDING_LOST,
              bound=max_samples_per_chunk(CHUNK_BYTES))
    out = work / f"{t.scenario}-{i}.mcap"
    proc, t_start = _start_run(work, f"{t.scenario}-{i}", out, rig, 8.0)
    t.kill_at_s = round(rnd.uniform(0.05, 3.0), 3)
    time.sleep(max(0.0, t_start + t.kill_at_s - time.monotonic()))
    io = _io_or_give_up(proc, t)
    if io is None:
        return t
    os.kill(io, signal.SIGSTOP if stop else signal.SIGKILL)
    t_kill = time.monotonic()
    try:
        stdout, stderr = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
        t.problems.append("run still running 60 s after the I/O process was stopped (unbounded wait)")
    t.detail["exit_after_s"] = round(time.monotonic() - t_kill, 2)
    t.rc = proc.returncode
    _traceback(stderr, t)
    if t.rc != t.expected_rc and "recorded to" in stdout:  # the file was complete: the run ended before the kill
        t.detail["void"] = f"the run ended before the kill (exit {t.rc}): {stdout.strip()[-300:]}"
        return t
    if t.rc != t.expected_rc:
        t.problems.append(f"exit {t.rc}, expected {t.expected_rc}")
    if "recording incomplete" not in stderr or "samples kept" not in stderr:
        t.problems.append(f"stderr does not name the cause and samples kept: {stderr.strip()[-300:]}")
    summary = _summary(stdout, t)
    if summary:
        _check_summary_output(summary, t)
    if _alive(io):
        t.problems.append("I/O process left running")
        os.kill(io, signal.SIGKILL)
    left = _shm_of(proc.pid)
    if left:
        t.problems.append(f"shared memory left behind: {left}")
    rec = _recording(out, t)
    # the consumed-but-unwritten samples: the run's own summary is not printed without --json,
    # so take the ring counters from the stderr line "N of M samples kept"
    kept = _kept_from(stderr)
    t.detail["kept_said"] = kept
    if rec is not None:
        if kept is not None and kept[0] != len(rec.samples):
            t.problems.append(f"said {kept[0]} samples kept, file has {len(rec.samples)}")
        emitted = kept[1] if kept is not None else len(rec.samples)
        taken = _taken(stderr, emitted)
        t.lost = max(0, taken - len(rec.samples))
        t.unrecordable = max(0, emitted - max(taken, len(rec.samples)))
        if t.bound is not None and t.lost > t.bound:
            t.problems.append(f"lost {t.lost} > bound {t.bound}")
    t.handled = not t.problems
    return t


def _kept_from(stderr: str) -> tuple[int, int] | None:
    import re

    m = re.search(r"(\d+|no) of (\d+) samples kept", stderr)
    if m is None:
        return None
    return (0 if m.group(1) == "no" else int(m.group(1))), int(m.group(2))


def _taken(stderr: str, emitted: int) -> int:
    """Samples the I/O process had taken from the ring (``taken N`` in the line), else ``emitted``."""
    import re

    m = re.search(r"(\d+) taken by the I/O process", stderr)
    return int(m.group(1)) if m else emitted


# ---------------------------------------------------------------------------- disk full
def _judge_disk_full(t: Trial, rc: int, stdout: str, stderr: str, out: Path, cause: str) -> None:
    """Exit 5 naming ``cause`` and the samples kept, the amplifier safe, the file holding exactly those samples."""
    t.rc = rc
    _traceback(stderr, t)
    try:
        early = json.loads(stdout) if rc == EXIT_FAULT else None
    except ValueError:
        early = None
    if isinstance(early, dict) and early.get("final_state") == "fault":
        # the run faulted (a host stall, on a loaded machine) before its file filled up: void, retried
        t.detail["void"] = (f"the run ended in a fault before the disk was full: "
                            f"{(early.get('fault') or {}).get('check')}")
        return
    if t.rc != t.expected_rc:
        t.problems.append(f"exit {t.rc}, expected {t.expected_rc}")
    if cause not in stderr:
        t.problems.append(f"cause ({cause}) not named: {stderr.strip()[-300:]}")
    summary = _summary(stdout, t)
    if summary:
        _check_summary_output(summary, t)
        _check_telemetry(summary, t)
    kept = _kept_from(stderr)
    rec = _recording(out, t)
    if rec is not None and (kept is None or kept[0] != len(rec.samples)):
        t.problems.append(f"said {kept} kept, file has {len(rec.samples)}")
    t.detail["kept_said"] = kept
    t.handled = not t.problems


def disk_full_tmpfs_trial(work: Path, rig: Path) -> Trial:
    """``run`` into a small tmpfs (root only, for ``mount``): "No space left on device"."""
    t = Trial(scenario="disk-full:tmpfs", expected_rc=EXIT_RECORDING_LOST)
    mnt = work / "tmpfs"
    mnt.mkdir(exist_ok=True)
    m = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={FSIZE_BYTES}", "tmpfs", str(mnt)], capture_output=True,
                       text=True)
    if m.returncode != 0:
        t.detail["skipped"] = f"mount failed (needs root): {m.stderr.strip()}"
        return t
    try:
        out = mnt / "full.mcap"
        cmd, _ = _run_cli(work, "disk-full-tmpfs", str(CONFIG), "--rig", str(rig), "--duration", "4",
                          "--out", str(out), sets=PLUMBING_SETS)
        t0 = time.monotonic()
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=TRIAL_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            t.problems.append(f"did not end within {TRIAL_TIMEOUT_S} s")
            return t
        t.wall_s = time.monotonic() - t0
        _judge_disk_full(t, p.returncode, p.stdout, p.stderr, out, "No space left on device")
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
    return t


def disk_full_fsize_trial(work: Path, rig: Path, i: int = 0) -> Trial:
    """``run`` whose I/O process may not grow its file much further (RLIMIT_FSIZE, no root needed).

    The limit is set on the running I/O process with ``prlimit`` (same user), not inherited
    from the campaign: the loop's shared-memory ring is sized before it and must not be
    refused. Python ignores SIGXFSZ, so the write past the limit fails with EFBIG, "File too
    large", as a full disk fails with ENOSPC.
    """
    t = Trial(scenario="disk-full:fsize", expected_rc=EXIT_RECORDING_LOST)
    out = work / f"fsize-{i}.mcap"
    t0 = time.monotonic()
    proc, _ = _start_run(work, f"disk-full-fsize-{i}", out, rig, 4.0)
    io = _io_or_give_up(proc, t)
    if io is None:
        return t
    limit = (out.stat().st_size if out.exists() else 0) + FSIZE_ROOM_BYTES
    resource.prlimit(io, resource.RLIMIT_FSIZE, (limit, limit))
    t.detail["fsize_limit_bytes"] = limit
    try:
        stdout, stderr = proc.communicate(timeout=TRIAL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
        t.problems.append(f"run still running {TRIAL_TIMEOUT_S} s after its file could not grow")
    t.wall_s = time.monotonic() - t0
    t.detail["file_bytes"] = out.stat().st_size if out.exists() else None
    _judge_disk_full(t, proc.returncode, stdout, stderr, out, "File too large")
    return t


# ---------------------------------------------------------------------------- bad zenoh config
def zenoh_config_trial(work: Path, rig: Path, kind: str) -> Trial:
    """A missing or garbage ``--zenoh-config``: exit 2, one line, no recording started."""
    t = Trial(scenario=f"zenoh-config:{kind}", expected_rc=EXIT_USAGE)
    cfg = work / f"{kind}.json5"
    if kind == "garbage":
        cfg.write_bytes(b"{ this is : not json5 ]]] \x00\xff")
    out = work / f"zenoh-{kind}.mcap"
    cmd = _cli("run", str(CONFIG), "--rig", str(rig), "--duration", "1", "--out", str(out), "--no-rt",
               "--zenoh-config", str(cfg), sets=("telemetry.enabled=true",))
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=TRIAL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        t.problems.append(f"did not end within {TRIAL_TIMEOUT_S} s")
        return t
    t.rc = p.returncode
    _traceback(p.stderr, t)
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    if t.rc != t.expected_rc:
        t.problems.append(f"exit {t.rc}, expected {t.expected_rc}")
    if len(lines) != 1 or str(cfg.name) not in lines[0]:
        t.problems.append(f"expected one line naming the file, got: {p.stderr.strip()[-300:]}")
    if out.exists():
        t.problems.append("a recording was started")
    t.handled = not t.problems
    return t


# ---------------------------------------------------------------------------- campaign
def _kind(scenario: str) -> str:
    """A trial's row: the scenario up to ':' (the disk-full trials keep their method)."""
    return scenario if scenario.startswith("disk-full") else scenario.split(":")[0]


def summarize(trials: list[Trial]) -> dict[str, dict[str, Any]]:
    """Per trial kind (:func:`_kind`): tried, handled, lost (samples), worst loss and its bound."""
    out: dict[str, dict[str, Any]] = {}
    for t in trials:
        if t.detail.get("skipped"):
            continue
        key = _kind(t.scenario)
        row = out.setdefault(key, {"tried": 0, "handled": 0, "lost_samples": 0, "max_lost": 0, "bound": t.bound,
                                   "unrecordable_samples": 0, "void": 0})
        if t.detail.get("void"):
            row["void"] += 1
            continue
        row["tried"] += 1
        row["handled"] += int(t.handled)
        row["lost_samples"] += t.lost
        row["max_lost"] = max(row["max_lost"], t.lost)
        row["unrecordable_samples"] += t.unrecordable
    return out


def _until_tried(make: Any, i: int, attempts: int = 3) -> list[Trial]:
    """Run a kill trial again (new kill time) while the run ended before the kill; voids are kept and counted."""
    out: list[Trial] = []
    for a in range(attempts):
        t = make(i * 10 + a)
        out.append(t)
        if not t.detail.get("void"):
            break
    return out


_BEGIN = "<!-- crash_campaign:begin -->"
_END = "<!-- crash_campaign:end -->"
_ROWS = {"fault-simulate": "every fault kind, `simulate`", "fault-run": "every fault kind, `run`",
         "kill-main": "SIGKILL of the `run` process", "kill-io": "SIGKILL of the I/O process",
         "stop-io": "SIGSTOP of the I/O process", "disk-full:fsize": "disk full (RLIMIT_FSIZE, no root)",
         "disk-full:tmpfs": "disk full (tmpfs, root)",
         "zenoh-config": "missing / garbage `--zenoh-config`"}


def write_doc(path: Path, report: dict[str, Any], command: str) -> None:
    """Replace the table between the campaign markers of ``path`` with this report's figures."""
    import platform

    lines = [_BEGIN, "",
             f"`.venv/bin/python {command}`, seed {report['seed']}, chunk {report['chunk_size_bytes']} bytes "
             f"(bound {report['summary'].get('kill-io', {}).get('bound')} samples), telemetry "
             f"{report.get('telemetry', 'off')}, watchdog {report.get('watchdog', 'relaxed')}, {report['wall_s']} s "
             f"on {os.cpu_count()} CPUs at a 1-min load average of "
             f"{' → '.join(str(x) for x in report.get('load_avg_1min', []))}, Python {platform.python_version()}, "
             f"{report.get('date', time.strftime('%Y-%m-%d'))}.", "",
             "| trial | tried | handled | lost samples (total / worst trial) | unrecordable samples | void |",
             "|---|---|---|---|---|---|"]
    for key, label in _ROWS.items():
        row = report["summary"].get(key)
        if row is None:
            skipped = [t for t in report["skipped"] if _kind(t["scenario"]) == key]
            if skipped:
                lines.append(f"| {label} | skipped: {skipped[0]['detail'].get('skipped')} | | | | |")
            continue
        lines.append(f"| {label} | {row['tried']} | {row['handled']} | {row['lost_samples']} / {row['max_lost']} "
                     f"| {row['unrecordable_samples']} | {row.get('void', 0)} |")
    bad = report["not_handled"]
    lines += ["", f"Not handled: {len(bad)}." + "".join(f" {t['scenario']}: {'; '.join(t['problems'])}." for t in bad)]
    kio = report["summary"].get("kill-io")
    if kio and kio["tried"]:
        lines += ["", f"Worst SIGKILL of the I/O process: {kio['max_lost']} samples lost, against the bound of "
                      f"{kio['bound']} (one chunk)."]
    lines += ["", _END]
    text = path.read_text()
    a, b = text.index(_BEGIN), text.index(_END) + len(_END)
    path.write_text(text[:a] + "\n".join(lines) + text[b:])


def main() -> int:
    """Run the campaign and print JSON; exit 1 if any trial was not handled."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20, help="SIGKILLs of the main process, and as many of the I/O process")
    ap.add_argument("--stops", type=int, default=3, help="SIGSTOPs of the I/O process")
    ap.add_argument("--seed", type=int, default=1, help="random kill times")
    ap.add_argument("--only", default=None, help="comma list of: fault,kill-main,kill-io,stop-io,disk-full,zenoh")
    ap.add_argument("--faults", default=None, help="comma list of fault kinds (default: all)")
    ap.add_argument("--keep", default=None, help="keep the recordings in this directory")
    ap.add_argument("--doc", default=None, help="also rewrite the figures table of this file (docs/reliability.md)")
    ap.add_argument("--from-json", default=None, help="with --doc: rewrite the table from this saved report "
                                                      "(the JSON this script printed) instead of running")
    args = ap.parse_args()
    if args.from_json:
        if not args.doc:
            ap.error("--from-json needs --doc")
        report = json.loads(Path(args.from_json).read_text())
        write_doc(Path(args.doc), report, str(report.get("command", "scripts/crash_campaign.py")))
        return 0
    rnd = random.Random(args.seed)
    only = set(args.only.split(",")) if args.only else None
    want = (lambda k: only is None or k in only)
    trials: list[Trial] = []
    t0 = time.monotonic()
    t_load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="crash-campaign-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rig = tolerant_rig(work)
        if want("fault"):
            for command in ("simulate", "run"):
                for kind in (args.faults.split(",") if args.faults else FAULTS):
                    trials.append(fault_trial(command, kind, work, rig))
        for i in range(args.kills):
            if want("kill-main"):
                trials += _until_tried(lambda j: kill_main_trial(work, rig, rnd, j), i)
            if want("kill-io"):
                trials += _until_tried(lambda j: kill_io_trial(work, rig, rnd, j), i)
        if want("stop-io"):
            for i in range(args.stops):
                trials += _until_tried(lambda j: kill_io_trial(work, rig, rnd, j, stop=True), i)
        if want("disk-full"):
            trials += _until_tried(lambda j: disk_full_fsize_trial(work, rig, j), 0)
            trials += _until_tried(lambda j: disk_full_tmpfs_trial(work, rig), 0)
        if want("zenoh"):
            for kind in ("missing", "garbage"):
                trials.append(zenoh_config_trial(work, rig, kind))
    real = [t for t in trials if not t.detail.get("void")]
    report = {"command": " ".join(["scripts/crash_campaign.py", *sys.argv[1:]]), "seed": args.seed,
              "kills": args.kills, "chunk_size_bytes": CHUNK_BYTES, "load_avg_1min": _load(t_load0),
              "telemetry": "on (loopback)", "watchdog": "the run file's (auto)", "date": time.strftime("%Y-%m-%d"),
              "wall_s": round(time.monotonic() - t0, 1), "summary": summarize(trials),
              "skipped": [asdict(t) for t in trials if t.detail.get("skipped")],
              "void": [asdict(t) for t in trials if t.detail.get("void")],
              "not_handled": [asdict(t) for t in real if not t.handled and not t.detail.get("skipped")],
              "trials": [asdict(t) for t in trials]}
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    if args.doc:
        write_doc(Path(args.doc), report, report["command"])
    return 0 if not report["not_handled"] else 1


def _load(at_start: float) -> list[float]:
    """The 1-min load average at the start and at the end (the host is shared)."""
    return [round(at_start, 2), round(os.getloadavg()[0], 2)]


if __name__ == "__main__":
    raise SystemExit(main())

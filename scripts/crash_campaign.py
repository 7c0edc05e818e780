#!/usr/bin/env python3
"""Fault campaign: inject every fault, kill the processes at random times, fill the disk; print JSON.

Each trial runs the real CLI (``python -m puncture_rt.cli.main``) in a subprocess, then
checks what a user would check afterwards:

* ``fault-simulate:<kind>``, ``fault-run:<kind>``: every :class:`FaultKind`, injected at
  0.4 s. Handled when the run ends in ``fault`` with the expected supervisor check, the
  fault event carries a black box, the exit code is right (``simulate`` 0, a fault being
  its result; ``run`` 4), the recording opens with ``replay info``, and its last sample
  has the amplifier at the run file's safe voltage (``supervisor.safe_voltage_V``), written
  without a write error.
* ``kill-main``: SIGKILL of the ``run`` process at a random time. Handled when its I/O
  process exits by itself without a traceback, the recording opens with ``replay info``,
  is contiguous and closed with a summary that says ``loop_lost``, and no ``puncture_rt_``
  shared-memory block of that run is left in /dev/shm (its exit code, −9, is the campaign's
  own SIGKILL and is not judged). Lost: samples the I/O process
  counted minus samples in the file (expected 0: it drains the ring before closing).
* ``kill-io``: SIGKILL of the I/O process at a random time. Handled when ``run`` exits 5,
  names the cause and the samples kept, the recording opens with ``replay info``, and
  the samples the I/O process had taken from the ring but not written are within the
  chunk bound (:func:`~puncture_rt.service.io_process.max_samples_per_chunk`). Lost: those
  samples. (What the loop emits after the I/O process died cannot be recorded by
  anyone; it is reported as ``unrecordable``, not as lost.)
* ``stop-io``: SIGSTOP of the I/O process. Handled when ``run`` exits 5 within 60 s
  (every join bounded) and the recording opens.
* ``disk-full``: ``run`` recording into a small tmpfs (needs root for ``mount``). Handled
  when it exits 5 naming "No space left on device" and the samples kept, and the file
  opens with ``replay info`` holding exactly the samples said to be kept.
* ``zenoh-config:<missing|garbage>``: exit 2 with one line on stderr, no file written.

    .venv/bin/python scripts/crash_campaign.py --kills 20 --seed 1 > campaign.json

The figures in docs/reliability.md come from this script (tried, handled, lost per trial kind).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import select
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "paper-cosine.toml"
#: Chunks small enough that a few seconds of run make many of them.
CHUNK_BYTES = 65536
#: --set values of every run: the supervisor's watchdogs relaxed for a shared VM that stalls.
BASE_SETS = ("telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES, f"recording.chunk_size_bytes={CHUNK_BYTES}")

#: kind -> (value, extra --set, supervisor checks that count as the right reaction)
FAULTS: dict[str, tuple[float, tuple[str, ...], tuple[str, ...]]] = {
    "force_nan": (0.0, (), ("force_nan",)),
    "position_nan": (0.0, (), ("position_nan",)),
    "force_stuck": (0.0, ("supervisor.stuck_samples=100",), ("force_stuck",)),
    "position_invalid": (0.0, (), ("position_invalid",)),
    "force_offset": (45000.0, ("supervisor.force_max_uN=40000",), ("force_limit", "force_out_of_range")),
    "late_tick": (10.0, ("supervisor.missed_deadlines_max=40",), ("watchdog_missed_deadlines",
                                                                  "watchdog_success_rate")),
    "read_error": (0.0, (), ("hal_read_error",)),
    "write_error": (0.0, (), ("hal_write_error",)),
}
EXIT_FAULT = 4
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


def tolerant_rig(dest: Path) -> Path:
    """hal/sim.toml with sensor headroom, as the tests use it (a VM stall must not flag a reading invalid)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from conftest import tolerant_rig_text

    p = dest / "tolerant.toml"
    p.write_text(tolerant_rig_text())
    return p


def replay_info(path: Path) -> tuple[int, dict[str, Any] | None, str]:
    """``replay info --json`` of a file: (exit code, parsed JSON or None, stderr)."""
    p = subprocess.run([sys.executable, "-m", "puncture_rt.cli.main", "replay", "info", str(path), "--json"],
                       capture_output=True, text=True, env=_env(), timeout=120)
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
    fault = f'faults=[{{kind="{kind}", at_s=0.4, duration_s=0.2, value={value}}}]'
    args = [command, str(CONFIG), "--rig", str(rig), "--duration", "0.8", "--out", str(out), "--json"]
    if command == "run":
        args.append("--no-rt")
    t0 = time.monotonic()
    p = subprocess.run(_cli(*args, sets=(*extra, fault)), capture_output=True, text=True, env=_env(), timeout=300)
    t.wall_s = time.monotonic() - t0
    t.rc = p.returncode
    _traceback(p.stderr, t)
    try:
        summary = json.loads(p.stdout)
    except ValueError:
        summary = {}
        t.problems.append(f"no JSON summary (exit {p.returncode}): {p.stderr.strip()[-300:]}")
    got = (summary.get("fault") or {}).get("check")
    t.detail.update(final_state=summary.get("final_state"), check=got)
    if summary.get("final_state") != "fault" or got not in checks:
        t.problems.append(f"expected a fault {checks}, got state {summary.get('final_state')} check {got}")
    if t.rc != t.expected_rc:
        t.problems.append(f"exit {t.rc}, expected {t.expected_rc}")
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


def _start_run(out: Path, rig: Path, duration: float) -> tuple[subprocess.Popen[str], str, float]:
    proc = subprocess.Popen(_cli("run", str(CONFIG), "--rig", str(rig), "--duration", str(duration), "--out", str(out),
                                 "--no-rt"), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    deadline = time.monotonic() + 120
    buf = ""
    assert proc.stderr is not None
    while time.monotonic() < deadline:
        r, _, _ = select.select([proc.stderr], [], [], 0.2)
        if r:
            line = proc.stderr.readline()
            buf += line
            if "running at" in line:
                return proc, buf, time.monotonic()
        if proc.poll() is not None:
            break
    proc.kill()
    raise RuntimeError(f"run did not start: {buf}")


def _ended(proc: subprocess.Popen[str], t: Trial) -> bool:
    """The run ended by itself before the kill (e.g. a host stall tripped the supervisor): a void trial."""
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        return False  # still running: the I/O process is really missing
    stdout, stderr = proc.communicate()
    why = [x for x in stdout.splitlines() if x.startswith("FAULT") or "final state" in x]
    t.rc = proc.returncode
    t.detail["void"] = f"the run ended before the kill (exit {proc.returncode}): {' / '.join(why)[-300:]}"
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
    proc, err0, t_start = _start_run(out, rig, 6.0)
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
    _traceback(err0 + stderr, t)
    left = _shm_of(proc.pid)
    if left:
        t.problems.append(f"shared memory left behind: {left}")
    rec = _recording(out, t)
    if rec is not None:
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


def kill_io_trial(work: Path, rig: Path, rnd: random.Random, i: int, *, stop: bool = False) -> Trial:
    """SIGKILL (or SIGSTOP) the I/O process at a random time; run must stop, exit 5 and say what it kept."""
    from puncture_rt.service.io_process import max_samples_per_chunk

    t = Trial(scenario="stop-io" if stop else "kill-io", expected_rc=EXIT_RECORDING_LOST,
              bound=max_samples_per_chunk(CHUNK_BYTES))
    out = work / f"{t.scenario}-{i}.mcap"
    proc, err0, t_start = _start_run(out, rig, 8.0)
    t.kill_at_s = round(rnd.uniform(0.05, 3.0), 3)
    time.sleep(max(0.0, t_start + t.kill_at_s - time.monotonic()))
    io = _io_pid(proc.pid)
    if io is None:
        if _ended(proc, t):
            return t
        proc.kill()
        proc.communicate()
        t.problems.append("no I/O process found")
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
    _traceback(err0 + stderr, t)
    if t.rc != t.expected_rc and "recorded to" in stdout:  # the file was complete: the run ended before the kill
        t.detail["void"] = f"the run ended before the kill (exit {t.rc}): {stdout.strip()[-300:]}"
        return t
    if t.rc != t.expected_rc:
        t.problems.append(f"exit {t.rc}, expected {t.expected_rc}")
    if "recording incomplete" not in stderr or "samples kept" not in stderr:
        t.problems.append(f"stderr does not name the cause and samples kept: {stderr.strip()[-300:]}")
    if "recorded to" in stdout:
        t.problems.append("printed 'recorded to' for a lost recording")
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
def disk_full_trial(work: Path, rig: Path, size: str = "400k") -> Trial:
    """``run`` into a small tmpfs: exit 5, the cause named, the kept samples stated and readable."""
    t = Trial(scenario="disk-full", expected_rc=EXIT_RECORDING_LOST)
    mnt = work / "tmpfs"
    mnt.mkdir(exist_ok=True)
    m = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True, text=True)
    if m.returncode != 0:
        t.detail["skipped"] = f"mount failed: {m.stderr.strip()}"
        return t
    try:
        out = mnt / "full.mcap"
        t0 = time.monotonic()
        p = subprocess.run(_cli("run", str(CONFIG), "--rig", str(rig), "--duration", "4", "--out", str(out), "--no-rt"),
                           capture_output=True, text=True, env=_env(), timeout=300)
        t.wall_s = time.monotonic() - t0
        t.rc = p.returncode
        _traceback(p.stderr, t)
        if t.rc != t.expected_rc:
            t.problems.append(f"exit {t.rc}, expected {t.expected_rc}")
        if "No space left on device" not in p.stderr:
            t.problems.append(f"cause not named: {p.stderr.strip()[-300:]}")
        if "recorded to" in p.stdout:
            t.problems.append("printed 'recorded to' for a lost recording")
        kept = _kept_from(p.stderr)
        rec = _recording(out, t)
        if rec is not None and (kept is None or kept[0] != len(rec.samples)):
            t.problems.append(f"said {kept} kept, file has {len(rec.samples)}")
        t.detail["kept_said"] = kept
        t.handled = not t.problems
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)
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
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=120)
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
def summarize(trials: list[Trial]) -> dict[str, dict[str, Any]]:
    """Per trial kind (scenario up to ':'): tried, handled, lost (samples), worst loss and its bound."""
    out: dict[str, dict[str, Any]] = {}
    for t in trials:
        if t.detail.get("skipped"):
            continue
        key = t.scenario.split(":")[0]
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
         "stop-io": "SIGSTOP of the I/O process", "disk-full": "disk full (tmpfs)",
         "zenoh-config": "missing / garbage `--zenoh-config`"}


def write_doc(path: Path, report: dict[str, Any], command: str) -> None:
    """Replace the table between the campaign markers of ``path`` with this report's figures."""
    import platform

    lines = [_BEGIN, "",
             f"`.venv/bin/python {command}`, seed {report['seed']}, chunk {report['chunk_size_bytes']} bytes "
             f"(bound {report['summary'].get('kill-io', {}).get('bound')} samples), {report['wall_s']} s on "
             f"{os.cpu_count()} CPUs, Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}.", "",
             "| trial | tried | handled | lost samples (total / worst trial) | unrecordable samples | void |",
             "|---|---|---|---|---|---|"]
    for key, label in _ROWS.items():
        row = report["summary"].get(key)
        if row is None:
            skipped = [t for t in report["skipped"] if t["scenario"].split(":")[0] == key]
            if skipped:
                lines.append(f"| {label} | skipped: {skipped[0]['detail'].get('skipped')} | | | | |")
            continue
        lines.append(f"| {label} | {row['tried']} | {row['handled']} | {row['lost_samples']} / {row['max_lost']} "
                     f"| {row['unrecordable_samples']} | {row.get('void', 0)} |")
    bad = report["not_handled"]
    lines += ["", f"Not handled: {len(bad)}." + "".join(f" {t['scenario']}: {'; '.join(t['problems'])}." for t in bad),
              "", _END]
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
    ap.add_argument("--keep", default=None, help="keep the recordings in this directory")
    ap.add_argument("--doc", default=None, help="also rewrite the figures table of this file (docs/reliability.md)")
    args = ap.parse_args()
    rnd = random.Random(args.seed)
    only = set(args.only.split(",")) if args.only else None
    want = (lambda k: only is None or k in only)
    trials: list[Trial] = []
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="crash-campaign-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rig = tolerant_rig(work)
        if want("fault"):
            for command in ("simulate", "run"):
                for kind in FAULTS:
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
            trials.append(disk_full_trial(work, rig))
        if want("zenoh"):
            for kind in ("missing", "garbage"):
                trials.append(zenoh_config_trial(work, rig, kind))
    real = [t for t in trials if not t.detail.get("void")]
    report = {"seed": args.seed, "kills": args.kills, "chunk_size_bytes": CHUNK_BYTES,
              "wall_s": round(time.monotonic() - t0, 1), "summary": summarize(trials),
              "skipped": [asdict(t) for t in trials if t.detail.get("skipped")],
              "void": [asdict(t) for t in trials if t.detail.get("void")],
              "not_handled": [asdict(t) for t in real if not t.handled and not t.detail.get("skipped")],
              "trials": [asdict(t) for t in trials]}
    json.dump(report, sys.stdout, indent=2)
    sys.stdout.write("\n")
    if args.doc:
        write_doc(Path(args.doc), report, " ".join(["scripts/crash_campaign.py", *sys.argv[1:]]))
    return 0 if not report["not_handled"] else 1


def doc_from_json(json_path: str, doc: str, command: str) -> None:
    """Rewrite the doc's table from a saved report (``python -c`` after a long run)."""
    write_doc(Path(doc), json.loads(Path(json_path).read_text()), command)


if __name__ == "__main__":
    raise SystemExit(main())

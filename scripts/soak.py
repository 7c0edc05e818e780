#!/usr/bin/env python3
"""Session soak: the real service at 10 kHz with viewers attached, watching loss and memory.

Runs ``puncture_rt.service.realtime.run`` (loop, shared-memory ring, I/O process writing
MCAP, Zenoh telemetry) for --minutes on the simulated rig, on a free loopback port, with:

* ``sub-early``: a Zenoh subscriber process (``TelemetrySubscriber``) started before the rig;
* ``sub-late``: one that joins --late-s after the start (inside the rig's 10 s history);
* ``sub-rejoin``: one that leaves at a third of the soak and rejoins at half of it;
* ``monitor``: ``puncture-rt monitor --json`` (its lines counted here);
* ``foxglove``: ``puncture-rt foxglove`` with the official ``@foxglove/ws-protocol`` client
  (tests/js/ws_count.mjs) decoding every sample, if node and tests/js are installed.

Every viewer's samples are compared with the recording: lost = recorded − received, and
what each viewer itself counted as lost (seq gaps, Zenoh's miss reports). The resident
memory of every process is sampled every --every s; growth is max − value at warm-up
(a fifth of the soak). Prints JSON.

    .venv/bin/python scripts/soak.py --minutes 60
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))
RIG = "soak"


def _rss_kib(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _zenoh_file(path: Path, *, listen: int | None = None, connect: int | None = None) -> Path:
    cfg: dict[str, Any] = {"mode": "peer", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
                           "listen": {"endpoints": [f"tcp/127.0.0.1:{listen}"] if listen else []}}
    if connect:
        cfg["connect"] = {"endpoints": [f"tcp/127.0.0.1:{connect}"]}
    path.write_text(json.dumps(cfg))
    return path


class _Intervals:
    """Distinct seqs seen, as merged [start, end) spans: constant memory for an in-order stream."""

    def __init__(self) -> None:
        self.spans: list[list[int]] = []
        self._lock = threading.Lock()

    def add(self, start: int, end: int) -> None:
        with self._lock:
            if self.spans and self.spans[-1][0] <= start <= self.spans[-1][1]:
                self.spans[-1][1] = max(self.spans[-1][1], end)
                return
            self.spans.append([start, end])
            self.spans.sort()
            merged: list[list[int]] = []
            for a, b in self.spans:
                if merged and a <= merged[-1][1]:
                    merged[-1][1] = max(merged[-1][1], b)
                else:
                    merged.append([a, b])
            self.spans = merged

    def total(self) -> int:
        with self._lock:
            return sum(b - a for a, b in self.spans)


# ------------------------------------------------------------------------------ subscriber role
def subscriber(args: argparse.Namespace) -> int:
    """One viewer process: follow the rig for --duration s (absent from --leave-at to --rejoin-at)."""
    from puncture_rt.telemetry.session import open_session
    from puncture_rt.telemetry.subscriber import TelemetrySubscriber

    t0 = time.monotonic()
    time.sleep(args.join_after)
    session = open_session(args.zenoh_config)
    seen = _Intervals()
    snaps = []

    def count(kind: str, _rig: str, payload: Any) -> None:
        if kind == "samples":
            seen.add(payload.first_seq, payload.first_seq + payload.count)

    try:
        periods = [(args.leave_at, args.rejoin_at)] if args.leave_at is not None else []
        t_end = t0 + args.duration
        sub = TelemetrySubscriber(session, RIG, on_message=count)
        for leave, rejoin in periods:
            time.sleep(max(0.0, t0 + leave - time.monotonic()))
            snaps.append(sub.snapshot())
            sub.close()
            time.sleep(max(0.0, t0 + rejoin - time.monotonic()))
            sub = TelemetrySubscriber(session, RIG, on_message=count)
        while time.monotonic() < t_end and not (sub.status or {}).get("final"):
            time.sleep(0.2)
        time.sleep(1.0)  # the last batches after the final status
        snaps.append(sub.snapshot())
        sub.close()
    finally:
        session.close()
    print(json.dumps({"samples_distinct": seen.total(), "intervals": seen.spans[:20], "snapshots": snaps},
                     default=str))
    return 0


# ------------------------------------------------------------------------------ the soak
def _spawn(cmd: list[str], **kw: Any) -> subprocess.Popen[str]:
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _me(*a: str) -> list[str]:
    return [sys.executable, str(Path(__file__).resolve()), "--role", "subscriber", *a]


def soak(args: argparse.Namespace) -> int:
    """Run the soak and print JSON."""
    from puncture_rt.config.controller import ControllerName
    from puncture_rt.config.loading import EMBEDDED, LoadedConfig, check_run_on_rig, load_run
    from puncture_rt.config.rig import RigConfig, with_sensor_headroom
    from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
    from puncture_rt.recording.reader import read_recording
    from puncture_rt.service.realtime import run

    soak_s = args.minutes * 60.0
    port, fox_port = _free_port(), _free_port()
    procs: dict[str, subprocess.Popen[str]] = {}
    rss: list[dict[str, Any]] = []
    done = threading.Event()
    monitor_count = {"samples": 0, "lost_before": 0, "lines": 0}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        service = _zenoh_file(tmp / "service.json5", listen=port)
        client = _zenoh_file(tmp / "client.json5", connect=port)
        total = soak_s + 20.0
        common = ["--zenoh-config", str(client)]
        procs["sub-early"] = _spawn(_me(*common, "--duration", str(total)))
        procs["sub-late"] = _spawn(_me(*common, "--duration", str(total), "--join-after", str(args.late_s)))
        procs["sub-rejoin"] = _spawn(_me(*common, "--duration", str(total), "--leave-at", str(soak_s / 3),
                                         "--rejoin-at", str(soak_s / 2)))
        cli = [sys.executable, "-m", "puncture_rt.cli.main"]
        procs["monitor"] = _spawn([*cli, "monitor", "--rig", RIG, *common, "--json", "--duration", str(total)])
        procs["foxglove"] = _spawn([*cli, "foxglove", "--rig", RIG, *common, "--port", str(fox_port), "--json",
                                    "--duration", str(total)])
        js = REPO / "tests" / "js"
        if (js / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
            procs["foxglove-client"] = _spawn(["node", str(js / "ws_count.mjs"), f"ws://127.0.0.1:{fox_port}",
                                               str(int(total * 1000))])

        def read_monitor() -> None:
            stream = procs["monitor"].stdout
            assert stream is not None
            for line in stream:
                try:
                    msg = json.loads(line)
                except ValueError:
                    continue
                monitor_count["lines"] += 1
                if msg.get("type") == "samples":
                    monitor_count["samples"] += int(msg["count"])
                    monitor_count["lost_before"] += int(msg["lost_before"])

        def watch() -> None:
            t0 = time.monotonic()
            while not done.wait(args.every):
                pids = {"service": os.getpid(), **{k: p.pid for k, p in procs.items()}}
                row = {k: _rss_kib(pid) for k, pid in pids.items()}
                for child in _children(os.getpid()):
                    if child not in pids.values():
                        row[f"service-child-{child}"] = _rss_kib(child)
                rss.append({"t_s": round(time.monotonic() - t0, 1), "rss_kib": row})

        fox_ready = threading.Event()

        def read_client_stderr() -> None:
            stream = procs["foxglove-client"].stderr
            assert stream is not None
            for line in stream:
                if line.strip() == "subscribed":
                    fox_ready.set()

        if "foxglove-client" in procs:
            threading.Thread(target=read_client_stderr, daemon=True).start()
        threading.Thread(target=read_monitor, daemon=True).start()
        threading.Thread(target=watch, daemon=True).start()
        time.sleep(2.0)  # the early viewers are up before the rig
        if "foxglove-client" in procs:  # a Foxglove client gets only what comes after it subscribed
            fox_ready.wait(60)
        run_cfg = load_run(REPO / "configs" / "paper-cosine.toml",
                           overrides=[*SUPERVISOR_OFF_OVERRIDES, "telemetry.enabled=true", f"telemetry.rig_name={RIG}"])
        rig = with_sensor_headroom(RigConfig())
        check_run_on_rig(run_cfg, rig, run_source="soak")
        cfg = LoadedConfig(run=run_cfg, rig=rig, run_source="configs/paper-cosine.toml + soak overrides",
                           rig_source=EMBEDDED + " with sensor headroom")
        out = tmp / "soak.mcap"
        # armed for the soak (reads, records, publishes every tick at 10 kHz), then 1 s of the scenario
        summary = run(cfg, controller=ControllerName(args.controller), duration_s=1.0, out_path=out, rt=False,
                      zenoh_config=str(service), install_signals=False, arm_s=soak_s).to_dict()
        done.set()  # memory is judged over the run, not while the recording is read back
        n_rec = len(read_recording(out).samples)
        results: dict[str, Any] = {}
        for name, p in procs.items():
            if name == "foxglove-client":
                p.stderr = None  # read by read_client_stderr
            try:
                stdout, stderr = p.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                p.terminate()
                stdout, stderr = p.communicate(timeout=30)
            if name == "monitor":
                results[name] = {**monitor_count, "exit": p.returncode}
                continue
            try:
                results[name] = {**json.loads(stdout.strip().splitlines()[-1]), "exit": p.returncode}
            except (ValueError, IndexError):
                results[name] = {"exit": p.returncode, "stderr": (stderr or "")[-500:]}
        done.set()
    viewers = {}
    for name in ("sub-early", "sub-late", "sub-rejoin"):
        r = results.get(name, {})
        snaps = r.get("snapshots") or [{}]
        viewers[name] = {"received": r.get("samples_distinct"), "missing_vs_recording": (
            n_rec - r["samples_distinct"] if isinstance(r.get("samples_distinct"), int) else None),
            "own_lost": [s.get("lost") for s in snaps], "zenoh_missed": [s.get("zenoh_missed") for s in snaps]}
    viewers["monitor"] = {"received": monitor_count["samples"], "missing_vs_recording": n_rec - monitor_count["samples"],
                          "own_lost": [monitor_count["lost_before"]]}
    fc = results.get("foxglove-client")
    if fc and fc.get("runs"):
        got = sum(r["count"] for r in fc["runs"])
        viewers["foxglove-client"] = {"received": got, "missing_vs_recording": n_rec - got,
                                      "own_lost": [r["lost"] for r in fc["runs"]], "first_seq": fc["runs"][0]["first"]}
    names = sorted({k for row in rss for k in row["rss_kib"]})
    warm = len(rss) // 5
    growth = {}
    for k in names:
        series = [row["rss_kib"].get(k) for row in rss[warm:] if row["rss_kib"].get(k) is not None]
        growth[k] = round((max(series) - series[0]) / 1024, 2) if len(series) > 1 else None
    result = {
        "minutes": args.minutes, "controller": args.controller, "final_state": summary["final_state"],
        "samples_recorded": n_rec, "ring_drops": summary["ring"]["sample_drops"],
        "telemetry": summary.get("telemetry"),
        "viewers": viewers, "rss_growth_after_warmup_mib": growth,
        "verdict": {
            "no_loss_or_counted": all(v["missing_vs_recording"] == 0 or (
                v["missing_vs_recording"] is not None and sum(x or 0 for x in v["own_lost"]) >= v["missing_vs_recording"])
                for k, v in viewers.items() if k != "sub-rejoin"),
            "rss_growth_below_5_mib": all(g is not None and g < 5.0 for g in growth.values()),
        },
        "processes": {k: {"exit": v.get("exit")} for k, v in results.items()},
        "rss_samples": rss if args.keep_rss else rss[-1:],
    }
    print(json.dumps(result, indent=2, default=str))
    return 0


def main() -> int:
    """Parse the arguments; the soak, or one of its subscriber processes."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--role", choices=["soak", "subscriber"], default="soak")
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--every", type=float, default=10.0, help="memory sampling period, s")
    ap.add_argument("--late-s", type=float, default=8.0, help="when the late viewer joins, s after the start")
    ap.add_argument("--controller", default="artdic")
    ap.add_argument("--keep-rss", action="store_true", help="print every memory sample")
    ap.add_argument("--zenoh-config", type=Path)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--join-after", type=float, default=0.0)
    ap.add_argument("--leave-at", type=float)
    ap.add_argument("--rejoin-at", type=float)
    args = ap.parse_args()
    return subscriber(args) if args.role == "subscriber" else soak(args)


if __name__ == "__main__":
    sys.exit(main())

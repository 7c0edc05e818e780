#!/usr/bin/env python
"""Benchmark: sample → remote-subscriber latency over Zenoh on loopback, printed as JSON.

The publisher (this process) stamps each synthetic record's ``t_ns`` with
``time.monotonic_ns()`` when it is produced at 10 kHz and hands records to
:class:`~puncture_rt.telemetry.publisher.TelemetryPublisher` every ``--drain-ms`` (as the
I/O process drains the ring), with the default 10 ms batching. Each subscriber runs in its
own process (``--role sub``), connects over tcp/127.0.0.1 and measures, for every record,
``monotonic_ns() at arrival - t_ns``. CLOCK_MONOTONIC is system-wide, so the two processes'
clocks agree on one host.

    .venv/bin/python scripts/bench_telemetry.py --duration 5

``--loop-lateness`` runs the real service instead (``puncture_rt.service.realtime.run``:
loop process, ring, I/O process publishing on Zenoh) for ``--duration`` s at 10 kHz with
0, 1 and 10 remote subscriber processes, interleaved over ``--repeat`` rounds, and reports
the median of the loop's lateness p99 for each N and its ratio to N = 0 (the target is
that it grows by no more than 10 %).

    .venv/bin/python scripts/bench_telemetry.py --loop-lateness --duration 10 --repeat 3
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import time
from typing import Any

import numpy as np

from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.telemetry.publisher import TelemetryPublisher
from puncture_rt.telemetry.session import loopback_overrides, open_session
from puncture_rt.telemetry.subscriber import TelemetrySubscriber

RIG = "bench"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _percentiles(lat_ns: np.ndarray) -> dict[str, float | int | None]:
    if lat_ns.size == 0:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    ms = lat_ns / 1e6
    return {"n": int(lat_ns.size), "p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max()), "min_ms": float(ms.min())}


def _run_subscriber(port: int, duration: float, rig: str = RIG) -> dict[str, Any]:
    lat_parts: list[np.ndarray] = []
    batch_lat: list[int] = []

    def on_message(kind: str, _rig: str, payload: Any) -> None:
        if kind != "samples":
            return
        now = time.monotonic_ns()
        t = payload.records["t_ns"].astype(np.int64)
        lat_parts.append(now - t)
        batch_lat.append(now - int(t[-1]))

    session = open_session(overrides=loopback_overrides(connect=[port], timeout_ms=5000))
    try:
        with TelemetrySubscriber(session, rig, on_message=on_message) as sub:
            print("ready", flush=True)
            sub.wait_for(lambda s: (s.snapshot()["age_s"] or 0) > 1.0, timeout=duration + 10)
            snap = sub.snapshot()
    finally:
        session.close()
    lat = np.concatenate(lat_parts) if lat_parts else np.zeros(0, np.int64)
    return {"per_sample": _percentiles(lat), "per_batch_last_sample": _percentiles(np.asarray(batch_lat)),
            "samples": snap["samples"], "gaps": snap["gaps"], "lost": snap["lost"]}


def _run_publisher(args: argparse.Namespace) -> dict[str, Any]:
    port = _free_port()
    subs = [subprocess.Popen([sys.executable, __file__, "--role", "sub", "--port", str(port),
                              "--duration", str(args.duration)], stdout=subprocess.PIPE, text=True)
            for _ in range(args.subscribers)]
    session = open_session(overrides=loopback_overrides(listen=[port]))
    results = []
    try:
        for p in subs:
            assert p.stdout is not None
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("subscriber process did not start")
        with TelemetryPublisher(session, RIG, batch_ms=args.batch_ms) as pub:
            deadline = time.monotonic() + 5
            while not pub.has_subscribers() and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.2)
            rate = args.rate_hz
            per_drain = max(1, int(round(rate * args.drain_ms / 1000)))
            n_total = int(rate * args.duration)
            seq = 0
            lag_ns: list[int] = []
            put_ns: list[int] = []
            t_start = time.monotonic_ns()
            while seq < n_total:
                target = t_start + int((seq + per_drain) * 1e9 / rate)
                while time.monotonic_ns() < target:
                    time.sleep(max(0.0, (target - time.monotonic_ns()) / 1e9 - 0.0002))
                n = min(per_drain, n_total - seq)
                rec = np.zeros(n, dtype=SAMPLE_DTYPE)
                rec["seq"] = np.arange(seq, seq + n)
                # stamp each record with the time it would have been produced
                rec["t_ns"] = t_start + (np.arange(seq, seq + n) * 1e9 / rate).astype(np.int64)
                t_put = time.monotonic_ns()
                lag_ns.append(t_put - target)
                sent = pub.publish_samples(rec, ["bench"])
                if sent:
                    put_ns.append(time.monotonic_ns() - t_put)
                seq += n
            pub.flush()
            stats: dict[str, Any] = dict(pub.stats)
            # how late the producer itself ran (included in the latency) and the cost of a put
            stats["producer_lag"] = _percentiles(np.asarray(lag_ns))
            stats["publish_call"] = _percentiles(np.asarray(put_ns))
        for p in subs:
            out, _ = p.communicate(timeout=args.duration + 20)
            results.append(json.loads(out.strip().splitlines()[-1]))
    finally:
        for p in subs:
            if p.poll() is None:
                p.kill()
        session.close()
    return {
        "benchmark": "telemetry_latency_loopback",
        "rate_hz": args.rate_hz, "batch_ms": args.batch_ms, "drain_ms": args.drain_ms,
        "duration_s": args.duration, "subscribers": args.subscribers,
        "publisher": stats, "results": results,
    }


# A run that is not stopped by this VM's scheduling stalls (the bench measures timing, not safety).
_OPEN_LIMITS = [*SUPERVISOR_OFF_OVERRIDES, "telemetry.enabled=true"]


def _loop_lateness(args: argparse.Namespace) -> dict[str, Any]:
    import statistics
    import tempfile
    from pathlib import Path

    from puncture_rt.config.controller import ControllerName
    from puncture_rt.config.loading import load_rig, load_run, resolve_on_rig
    from puncture_rt.config.rig import with_sensor_headroom
    from puncture_rt.service.realtime import run

    repo = Path(__file__).resolve().parents[1]
    counts = [int(c) for c in args.subscriber_counts.split(",")]
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        # wide sensor ranges, so that a host stall cannot end the run (the opened limits are checked on them)
        run_file = repo / "configs" / "paper-cosine.toml"
        cfg = resolve_on_rig(run_file, with_sensor_headroom(load_rig(load_run(run_file).rig_path(run_file))),
                             rig_source="sim rig with sensor headroom", overrides=_OPEN_LIMITS)
        rig_name = cfg.rig.name
        for rep in range(args.repeat):
            for n in counts:
                port = _free_port()
                subs = [subprocess.Popen([sys.executable, __file__, "--role", "sub", "--port", str(port),
                                          "--rig", rig_name, "--duration", str(args.duration)],
                                         stdout=subprocess.PIPE, text=True) for _ in range(n)]
                try:
                    summary = run(cfg, controller=ControllerName.ARTDIC, duration_s=args.duration,
                                  out_path=Path(tmp) / f"r{rep}-{n}.mcap",
                                  zenoh_overrides=loopback_overrides(listen=[port]), install_signals=False).to_dict()
                    received = []
                    for p in subs:
                        out, _ = p.communicate(timeout=args.duration + 30)
                        received.append(json.loads(out.strip().splitlines()[-1])["samples"])
                finally:
                    for p in subs:
                        if p.poll() is None:
                            p.kill()
                t = summary["timing"]
                rows.append({"round": rep, "subscribers": n, "lateness_p50_us": t.get("lateness_p50_us"),
                             "lateness_p99_us": t.get("lateness_p99_us"), "lateness_max_us": t.get("lateness_max_us"),
                             "missed_periods": t.get("missed_periods"), "ticks": t.get("ticks"),
                             "telemetry_ok": (summary.get("telemetry") or {}).get("ok"),
                             "samples_per_subscriber": received})
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    med = {n: statistics.median(r["lateness_p99_us"] for r in rows if r["subscribers"] == n) for n in counts}
    missed = {n: statistics.median(r["missed_periods"] for r in rows if r["subscribers"] == n) for n in counts}
    base = med[counts[0]]
    return {
        "benchmark": "loop_lateness_vs_subscribers", "duration_s": args.duration, "repeat": args.repeat,
        "median_lateness_p99_us": {str(n): v for n, v in med.items()},
        "median_missed_periods": {str(n): v for n, v in missed.items()},
        "p99_ratio_to_no_subscribers": {str(n): (v / base if base else None) for n, v in med.items()},
        "target": "p99 grows by no more than 10 % (ratio <= 1.10)",
        "rows": rows,
    }


def main() -> None:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=["pub", "sub"], default="pub")
    ap.add_argument("--port", type=int, default=0, help="(sub role) publisher's port")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds of samples")
    ap.add_argument("--rate-hz", type=float, default=10_000.0, help="sample rate")
    ap.add_argument("--batch-ms", type=float, default=10.0, help="TelemetryPublisher batch period")
    ap.add_argument("--drain-ms", type=float, default=1.0, help="how often the I/O side hands records over")
    ap.add_argument("--subscribers", type=int, default=1, help="remote subscriber processes")
    ap.add_argument("--loop-lateness", action="store_true",
                    help="measure the real loop's tick lateness with 0, 1 and 10 subscribers")
    ap.add_argument("--subscriber-counts", default="0,1,10", help="with --loop-lateness: N values")
    ap.add_argument("--repeat", type=int, default=3, help="with --loop-lateness: interleaved rounds")
    ap.add_argument("--rig", default=RIG, help="(sub role) rig name to follow")
    args = ap.parse_args()
    if args.role == "sub":
        print(json.dumps(_run_subscriber(args.port, args.duration, args.rig)), flush=True)
        return
    print(json.dumps(_loop_lateness(args) if args.loop_lateness else _run_publisher(args), indent=2))


if __name__ == "__main__":
    main()

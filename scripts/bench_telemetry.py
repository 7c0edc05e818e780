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

TODO(loop-lateness): ``--loop-lateness`` should run the real fixed-rate loop (loop
process + I/O process publishing) with ``--subscribers N`` remote subscribers and report
the loop's tick lateness p50/p99/max per N. That needs the real-time loop runner, which is
not wired yet; until then the flag reports ``"not_implemented"`` instead of numbers.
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

from puncture_rt.recording.schema import SAMPLE_DTYPE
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


def _run_subscriber(port: int, duration: float) -> dict[str, Any]:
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
        with TelemetrySubscriber(session, RIG, on_message=on_message) as sub:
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
        "loop_lateness": "not_implemented (TODO: needs the real-time loop runner)" if args.loop_lateness else None,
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
                    help="TODO: measure loop tick lateness with N subscribers (needs the RT loop; not implemented)")
    args = ap.parse_args()
    if args.role == "sub":
        print(json.dumps(_run_subscriber(args.port, args.duration)), flush=True)
        return
    print(json.dumps(_run_publisher(args), indent=2))


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Follow a puncture-rt rig with nothing but eclipse-zenoh and numpy (no puncture-rt installed).

Everything this program knows about the wire comes from docs/telemetry.md:

* ``puncture/<rig>/samples``: one JSON header line, ``\\n``, then ``count`` packed records
  whose layout the header's ``dtype`` gives;
* ``puncture/<rig>/status`` and ``puncture/<rig>/events``: UTF-8 JSON objects;
* ``puncture/<rig>/info``: a queryable answering a JSON object.

With ``zenoh.ext`` (part of eclipse-zenoh 1.x) it subscribes with AdvancedSubscriber: it
gets the rig's history (the last 10 s of samples, every event, the last status) when it
starts after the rig, recovers lost batches, and reports what it could not recover; with
``--plain`` it uses plain subscribers (live only). Either way every loss is counted and
printed: a seq gap, Zenoh's miss reports, and samples before the first one received.

Usage::

    python3 docs/examples/subscribe.py                          # rigs on this host (ports 7447-7450)
    python3 docs/examples/subscribe.py -e tcp/10.0.0.5:7447     # a rig elsewhere (its config must listen there)
    python3 docs/examples/subscribe.py --listen tcp/127.0.0.1:7500 --json   # let the rig connect to us

``--json`` prints one JSON object per message (``{"key", "type", "payload"}``; for samples
the header plus the newest record) instead of a line of text; the test suite runs it so.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import numpy as np
import zenoh

lock = threading.Lock()


def emit(args: argparse.Namespace, key: str, kind: str, payload: dict, text: str) -> None:
    with lock:
        if args.json:
            print(json.dumps({"key": key, "type": kind, "payload": payload}), flush=True)
        else:
            print(text, flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-e", "--connect", action="append", default=[], help="Zenoh endpoint of the rig")
    ap.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on instead")
    ap.add_argument("--rig", default="*", help="rig name (default: every rig)")
    ap.add_argument("--duration", type=float, default=None, help="stop after this long, s")
    ap.add_argument("--json", action="store_true", help="one JSON object per message")
    ap.add_argument("--plain", action="store_true", help="plain subscribers: no history, no recovery")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")  # the rig does not answer multicast
    conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    # a rig listens on the first free port of 7447-7450: try them all
    connect = args.connect or ([] if args.listen else [f"tcp/127.0.0.1:{p}" for p in range(7447, 7451)])
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    # retry a missing rig every 200 ms at most (Zenoh's default backs off to 4 s: a late start)
    conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 200, "period_increase_factor": 2}')
    lost = {"gap": 0, "before_first": 0, "zenoh_missed": 0}
    next_seq: dict[str, int] = {}

    def on_samples(sample: zenoh.Sample) -> None:
        head, body = sample.payload.to_bytes().split(b"\n", 1)
        h = json.loads(head)
        key = str(sample.key_expr)
        with lock:  # count every loss: a gap, or the samples before the first one received
            nxt = next_seq.get(key)
            if nxt is None and h["first_seq"] > 0:
                lost["before_first"] += h["first_seq"]
            elif nxt is not None and h["first_seq"] > nxt:
                lost["gap"] += h["first_seq"] - nxt
            next_seq[key] = h["first_seq"] + h["count"]
        dtype = np.dtype([(name, typ) for name, typ in h["dtype"]])
        rec = np.frombuffer(body, dtype=dtype, count=h["count"])
        last = {name: rec[name][-1].item() for name in dtype.names}
        last["phase_name"] = h["phase_names"][last["phase"]]
        emit(args, str(sample.key_expr), "samples", {"header": h, "last": last},
             f"samples  seq {h['first_seq']}..{h['first_seq'] + h['count'] - 1}  "
             f"f {last['f_un']:8.2f} µN (f_d {last['f_ref_un']:8.2f})  x {last['x_um']:7.3f} µm  "
             f"{last['phase_name']}")

    def on_status(sample: zenoh.Sample) -> None:
        st = json.loads(sample.payload.to_bytes())
        force = st["force"] or {}
        emit(args, str(sample.key_expr), "status", st,
             f"status   {st['state']:9s} {st['phase'] or '-':10s} {st['controller'] or '-':8s} "
             f"e_f {force.get('error_un')} µN  missed {st['loop']['missed_deadlines']}  "
             f"ring drops {st['drops']['ring']}  fault {st['fault']}{'  (final)' if st['final'] else ''}")
        if st["final"]:  # the run ended: say what was lost
            report_lost()

    def report_lost() -> None:
        with lock:
            counts = dict(lost)
        total = sum(counts.values())
        emit(args, "", "lost", counts, f"lost {total} ({', '.join(f'{k} {v}' for k, v in counts.items())})")

    def on_event(sample: zenoh.Sample) -> None:
        ev = json.loads(sample.payload.to_bytes())
        emit(args, str(sample.key_expr), "event", ev, f"event    #{ev['event_seq']} {ev['kind']} {ev}")

    def on_miss(miss) -> None:  # zenoh.ext: puts the rig published that could not be recovered
        with lock:
            lost["zenoh_missed"] += miss.nb

    def subscribe(key: str, callback):
        try:
            from zenoh import ext
        except ImportError:
            ext = None
        if args.plain or ext is None:
            return session.declare_subscriber(key, callback)
        sub = ext.declare_advanced_subscriber(
            session, key, callback, history=ext.HistoryConfig(detect_late_publishers=True),
            recovery=ext.RecoveryConfig(periodic_queries=None, heartbeat=True), subscriber_detection=True)
        sub.sample_miss_listener(on_miss)
        return sub

    session = zenoh.open(conf)
    try:
        subs = [subscribe(f"puncture/{args.rig}/samples", on_samples),
                subscribe(f"puncture/{args.rig}/status", on_status),
                subscribe(f"puncture/{args.rig}/events", on_event)]
        emit(args, "", "ready", {}, "listening; Ctrl-C stops")
        t_end = None if args.duration is None else time.monotonic() + args.duration
        asked = False
        while t_end is None or time.monotonic() < t_end:
            if not asked:  # ask the info queryable once a rig has shown up
                for reply in session.get(f"puncture/{args.rig}/info", timeout=1.0):
                    if reply.ok is not None:
                        info = json.loads(reply.ok.payload.to_bytes())
                        emit(args, str(reply.ok.key_expr), "info", info,
                             f"info     {info['rig']} {info['source']} puncture-rt {info['software']['version']}")
                        asked = True
            time.sleep(0.2)
        for sub in subs:
            sub.undeclare()
    except KeyboardInterrupt:
        pass
    finally:
        report_lost()
        session.close()  # always: zenoh-python can hang at exit with an open session
    return 0


if __name__ == "__main__":
    sys.exit(main())

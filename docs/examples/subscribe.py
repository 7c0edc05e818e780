#!/usr/bin/env python3
"""Follow a puncture-rt rig with nothing but eclipse-zenoh and numpy (no puncture-rt installed).

Everything this program knows about the wire comes from docs/telemetry.md:

* ``puncture/<rig>/samples``: one JSON header line, ``\\n``, then ``count`` packed records
  whose layout the header's ``dtype`` gives;
* ``puncture/<rig>/status`` and ``puncture/<rig>/events``: UTF-8 JSON objects;
* ``puncture/<rig>/info``: a queryable answering a JSON object.

Usage::

    python3 docs/examples/subscribe.py                          # the rig on this host (tcp/127.0.0.1:7447)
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
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")  # the rig does not answer multicast
    conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    connect = args.connect or ([] if args.listen else ["tcp/127.0.0.1:7447"])
    conf.insert_json5("connect/endpoints", json.dumps(connect))

    def on_samples(sample: zenoh.Sample) -> None:
        head, body = sample.payload.to_bytes().split(b"\n", 1)
        h = json.loads(head)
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

    def on_event(sample: zenoh.Sample) -> None:
        ev = json.loads(sample.payload.to_bytes())
        emit(args, str(sample.key_expr), "event", ev, f"event    #{ev['event_seq']} {ev['kind']} {ev}")

    session = zenoh.open(conf)
    try:
        subs = [session.declare_subscriber(f"puncture/{args.rig}/samples", on_samples),
                session.declare_subscriber(f"puncture/{args.rig}/status", on_status),
                session.declare_subscriber(f"puncture/{args.rig}/events", on_event)]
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
        session.close()  # always: zenoh-python can hang at exit with an open session
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Decode a recording with the ecosystem's own tools and count disagreements with our reader.

    .venv/bin/python scripts/check_interop.py [FILE.mcap] [--duration S]

Without FILE, records the paper's cosine run (6 s, ARETDIC_I, so it does not fault) to a
temporary file first. Prints JSON: for mcap-ros2-support, rosbags and the Foxglove
JavaScript decoders (@mcap/core + @foxglove/rosmsg + @foxglove/rosmsg2-serialization,
when node/npm are present), the messages decoded and the (message, field) mismatches
against ``read_recording``; and ``pymcap-cli doctor``'s summary. The decoders are the
ones tests/test_interop.py runs (imported from there, not copied).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _node import npm_ready  # noqa: E402
from test_interop import (decode_foxglove_js, decode_mcap_ros2, decode_rosbags, mcap_doctor,  # noqa: E402
                          mismatches, same_events)

from puncture_rt.recording.reader import read_recording  # noqa: E402


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("file", nargs="?", type=Path, default=None,
                    help="recording to check (default: record the paper's cosine run first)")
    ap.add_argument("--duration", type=float, default=None,
                    help="length of the run recorded without FILE, s (default: the scenario's, 6 s)")
    args = ap.parse_args(argv)
    tmp = None
    if args.file is not None:
        path = args.file
        if not path.is_file():
            ap.error(f"{path}: no such file")  # exit 2, one line, like the CLI
    else:
        from puncture_rt.config.controller import ControllerName
        from puncture_rt.config.loading import resolve
        from puncture_rt.run.clocks.lockstep import simulate

        tmp = tempfile.TemporaryDirectory()
        path = Path(tmp.name) / "cosine.mcap"
        simulate(resolve(None), controller=ControllerName.ARETDIC_I, out_path=path, duration_s=args.duration)
    rec = read_recording(path)
    out: dict[str, object] = {"file": str(path), "samples": len(rec.samples), "events": len(rec.events)}
    decoders = {"mcap-ros2-support": lambda: decode_mcap_ros2(path), "rosbags": lambda: decode_rosbags(path)}
    why = npm_ready()
    if why is None:
        decoders["foxglove-js"] = lambda: decode_foxglove_js(path, ROOT / "tests" / "js")[:2]
    else:
        out["foxglove-js"] = {"skipped": why}
    for name, run in decoders.items():
        cols, events = run()
        out[name] = {"messages": len(cols["seq"]) + len(events), "samples": len(cols["seq"]),
                     "events": len(events), "sample_field_mismatches": mismatches(cols, rec),
                     "fields_compared": len(cols), "events_equal": same_events(events, rec)}
    doc = mcap_doctor(path)
    out["mcap-doctor"] = {k: doc[k] for k in ("errors", "warnings", "info", "messages", "chunks", "complete")}
    print(json.dumps(out, indent=2))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

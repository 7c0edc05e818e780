#!/usr/bin/env python3
"""Soak test: the real service for a long run, watching memory, drops and the recording.

Runs ``puncture_rt.service.realtime.run`` (loop process, shared-memory ring, I/O process
writing MCAP, Zenoh telemetry on) for --minutes on the simulated rig. It samples the
resident memory of this process and its children every --every seconds, then reads the
recording back and checks that every tick is there. Prints JSON; the verdicts compare
memory growth and drops with the limits given on the command line.

    .venv/bin/python scripts/soak.py --minutes 10
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import load_rig, load_run, resolve_on_rig
from puncture_rt.config.rig import with_sensor_headroom
from puncture_rt.service.realtime import run
from puncture_rt.recording.reader import read_recording

REPO = Path(__file__).resolve().parents[1]
# timing limits opened: the soak measures endurance, and this VM stalls for milliseconds
_OPEN = list(SUPERVISOR_OFF_OVERRIDES)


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


def main() -> int:
    """Run the soak and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--every", type=float, default=5.0, help="memory sampling period, s")
    ap.add_argument("--controller", default="artdic", choices=[c.value for c in ControllerName])
    ap.add_argument("--max-growth-mib", type=float, default=20.0, help="verdict: RSS growth after warm-up")
    ap.add_argument("--no-telemetry", action="store_true")
    ap.add_argument("--mode", choices=["armed", "control"], default="armed",
                    help="armed: the loop holds the armed state (reads, records, publishes at full rate, output at "
                         "the safe voltage) for the whole soak, then runs 1 s of the scenario; control: the scenario "
                         "runs throughout (on a host that stalls, TDE can diverge and end it early)")
    args = ap.parse_args()
    samples: list[dict[str, Any]] = []
    done = threading.Event()
    t0 = time.monotonic()

    def watch() -> None:
        me = os.getpid()
        while not done.wait(args.every):
            procs = {p: _rss_kib(p) for p in [me, *_children(me)]}
            samples.append({"t_s": round(time.monotonic() - t0, 1),
                            "rss_kib": {str(p): r for p, r in procs.items() if r is not None}})

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "soak.mcap"
        # the opened limits are checked on the widened sensors (the sim rig's own range is ±2000 µN)
        run_file = REPO / "configs" / "paper-cosine.toml"
        cfg = resolve_on_rig(run_file, with_sensor_headroom(load_rig(load_run(run_file).rig_path(run_file))),
                             rig_source="sim rig with sensor headroom",
                             overrides=[*_OPEN, f"telemetry.enabled={'false' if args.no_telemetry else 'true'}"])
        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        soak_s = args.minutes * 60.0
        if args.mode == "armed":
            summary = run(cfg, controller=ControllerName(args.controller), duration_s=1.0, out_path=out,
                          install_signals=False, arm_s=soak_s).to_dict()
        else:
            summary = run(cfg, controller=ControllerName(args.controller), duration_s=soak_s, out_path=out,
                          install_signals=False).to_dict()
        done.set()
        rec = read_recording(out)
        seq = rec.samples["seq"]
        contiguous = bool(np.array_equal(seq, np.arange(len(seq))))
        size_mib = out.stat().st_size / 2**20
    totals = [sum(s["rss_kib"].values()) / 1024 for s in samples]
    warm = len(totals) // 5  # after a fifth of the run
    growth = (max(totals[warm:]) - totals[warm]) if len(totals) > warm + 1 else None
    t = summary["timing"]
    result = {
        "minutes": args.minutes, "mode": args.mode, "controller": args.controller,
        "final_state": summary["final_state"],
        "fault": summary["fault"], "ticks": t["ticks"], "missed_periods": t["missed_periods"],
        "ring_drops": summary["ring"]["sample_drops"], "samples_recorded": len(seq), "seq_contiguous": contiguous,
        "recording_complete": summary.get("recording_complete"), "file_mib": size_mib,
        "telemetry": summary.get("telemetry"),
        "rss_total_mib_first_last": [totals[0], totals[-1]] if totals else None,
        "rss_growth_after_warmup_mib": growth,
        "verdict": {"no_drops": summary["ring"]["sample_drops"] == 0, "every_tick_recorded": contiguous,
                    "memory_flat": growth is not None and growth <= args.max_growth_mib},
        "rss_samples": samples,
    }
    print(json.dumps(result, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())

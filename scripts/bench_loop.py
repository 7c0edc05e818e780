#!/usr/bin/env python
"""Benchmark the fixed-rate loop on the simulated rig against ``cyclictest``.

Runs ``puncture_rt.loop.realtime.run`` for ``--duration`` s at each ``--rates`` (default
10 kHz and 20 kHz) with recording on and the best-effort real-time setup, then runs
``cyclictest`` (Debian package ``rt-tests``) at the same interval for the same time and
prints one JSON document: our lateness p50/p99/p99.9/max, missed deadlines, per-part and
per-tick compute time, cyclictest's percentiles from its histogram, and the ratio of our
p99 lateness to cyclictest's p99.

The supervisor's watchdogs and limits are opened wide (and the sim's position range
widened) so that a stall or a controller excursion does not end the benchmark early:
this measures timing, not control. ``cyclictest`` missing is reported, not fatal.

Usage::

    .venv/bin/python scripts/bench_loop.py --duration 10
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES

REPO = Path(__file__).resolve().parents[1]

_WIDE = ["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES]


def _percentiles_from_hist(hist: dict[int, int], overflows: int, total: int) -> dict[str, float | None]:
    """p50/p99/p99.9 (µs) from cyclictest's 1-µs histogram (overflows count as beyond the last bin)."""
    out: dict[str, float | None] = {}
    if total <= 0:
        return {"p50_us": None, "p99_us": None, "p999_us": None}
    for name, q in (("p50_us", 0.5), ("p99_us", 0.99), ("p999_us", 0.999)):
        need = q * total
        acc = 0
        val: float | None = None
        for us in sorted(hist):
            acc += hist[us]
            if acc >= need:
                val = float(us)
                break
        out[name] = val if val is not None else float("inf")  # in the overflow bucket
    out["overflows"] = float(overflows)
    return out


def run_cyclictest(interval_us: int, duration_s: float, cpu: int | None, hist_us: int = 1000) -> dict[str, Any]:
    """Run cyclictest once (SCHED_FIFO 80, one thread, mlockall) and parse its histogram."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return {"available": False,
                "reason": "cyclictest not found (Debian: apt-get install rt-tests)"}
    cmd = [exe, "-m", "-q", "-t", "1", "-p", "80", "-i", str(interval_us), "-D", f"{max(1, round(duration_s))}",
           "-h", str(hist_us)]
    if cpu is not None:
        cmd += ["-a", str(cpu)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"available": True, "ok": False, "reason": str(exc), "command": " ".join(cmd)}
    hist: dict[int, int] = {}
    info: dict[str, Any] = {"available": True, "ok": proc.returncode == 0, "command": " ".join(cmd)}
    total = overflows = 0
    for line in proc.stdout.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)$", line.strip())
        if m:
            hist[int(m.group(1))] = int(m.group(2))
            continue
        for key, name in (("Total", "total"), ("Min Latencies", "min_us"), ("Avg Latencies", "avg_us"),
                          ("Max Latencies", "max_us"), ("Histogram Overflows", "overflows")):
            m2 = re.match(rf"^# {key}:\s+(\d+)", line)
            if m2:
                info[name] = int(m2.group(1))
    total = int(info.get("total", sum(hist.values())))
    overflows = int(info.get("overflows", 0))
    info.update(_percentiles_from_hist(hist, overflows, total))
    if proc.returncode != 0:
        info["stderr"] = proc.stderr.strip()[-500:]
    return info


def run_loop(rate_hz: float, duration_s: float, controller: str, out_dir: Path, rt: bool) -> dict[str, Any]:
    """One real-time run on the (widened) sim rig with recording; the timing part of its summary."""
    from puncture_rt.config.controller import ControllerName
    from puncture_rt.config.loading import resolve
    from puncture_rt.config.rig import with_sensor_headroom
    from puncture_rt.loop.realtime import run

    cfg = resolve(REPO / "configs" / "paper-cosine.toml", overrides=_WIDE)
    cfg = dataclasses.replace(cfg, rig=with_sensor_headroom(cfg.rig), rig_source="sim rig with sensor headroom")
    out = out_dir / f"bench-{int(rate_hz)}.mcap"
    s = run(cfg, controller=ControllerName(controller), duration_s=duration_s, rate_hz=rate_hz, out_path=out,
            rt=rt).to_dict()
    t = s["timing"]
    parts = s.get("parts") or {}
    return {
        "rate_hz": s["rate_hz"], "duration_s": s["duration_s"], "final_state": s["final_state"],
        "fault": s["fault"], "stop_reason": s["stop_reason"],
        "lateness_us": {"p50": t.get("lateness_p50_us"), "p99": t.get("lateness_p99_us"),
                        "p999": t.get("lateness_p999_us"), "max": t.get("lateness_max_us"),
                        "mean": t.get("lateness_mean_us")},
        "ticks": t["ticks"], "missed_deadlines": t["missed_periods"], "late_ticks": t["late_ticks"],
        "missed_fraction": t["missed_periods"] / max(1, t["ticks"] + t["missed_periods"]),
        "tick_compute_us": parts.get("tick"), "parts_us": {k: v for k, v in parts.items() if k != "tick"},
        "samples_recorded": (s.get("io") or {}).get("samples_written"), "ring_drops": s["ring"]["sample_drops"],
        "recording_complete": s.get("recording_complete"), "rt_setup": s["rt_setup"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per rate (default 30)")
    ap.add_argument("--rates", type=float, nargs="+", default=[10_000.0, 20_000.0], help="loop rates, Hz")
    ap.add_argument("--controller", default="artdic", help="controller (default artdic)")
    ap.add_argument("--no-rt", action="store_true", help="skip the real-time setup")
    ap.add_argument("--no-cyclictest", action="store_true", help="do not run cyclictest")
    ap.add_argument("--out-dir", type=Path, default=None, help="keep the recordings here (default: temp dir)")
    args = ap.parse_args(argv)

    import os

    cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    results: dict[str, Any] = {"duration_s": args.duration, "controller": args.controller, "cpu": cpu,
                               "nproc": os.cpu_count(), "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = args.out_dir or Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        for rate in args.rates:
            ours = run_loop(rate, args.duration, args.controller, out_dir, rt=not args.no_rt)
            entry: dict[str, Any] = {"rate_hz": rate, "loop": ours}
            if not args.no_cyclictest:
                ct = run_cyclictest(round(1e6 / rate), args.duration, cpu)
                entry["cyclictest"] = ct
                p99 = ours["lateness_us"]["p99"]
                ct99 = ct.get("p99_us")
                entry["p99_ratio_ours_to_cyclictest"] = (p99 / ct99) if p99 is not None and ct99 else None
            if rate == 10_000.0:  # the targets at 10 kHz
                tick = ours["tick_compute_us"] or {}
                ratio = entry.get("p99_ratio_ours_to_cyclictest")
                entry["targets_10kHz"] = {
                    "missed_fraction": {"value": ours["missed_fraction"], "target": 1e-4,
                                        "met": ours["missed_fraction"] <= 1e-4},
                    "median_tick_compute_us": {"value": tick.get("median_us"), "target": 15.0,
                                               "met": (tick.get("median_us") or 1e9) <= 15.0},
                    "p99_ratio_to_cyclictest": {"value": ratio, "target": 2.0,
                                                "met": ratio is not None and ratio <= 2.0},
                }
            results["runs"].append(entry)
    json.dump(results, sys.stdout, indent=2, default=str)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""How many times faster than real time a 6 s lockstep run goes, recording included.

Prints JSON: the median over --repeat runs of the real-time factor (simulated s per
wall s) with MCAP recording on and off, and where the time of one tick goes (the loop
body's parts, timed separately in the same process).

    .venv/bin/python scripts/bench_sim.py --repeat 5
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.hal.base import Measurement
from puncture_rt.hal.rig import make_rig
from puncture_rt.loop.lockstep import simulate


def _parts(cfg_path: str, controller: ControllerName, n: int) -> dict[str, float]:
    """Median ns per call of the rig tick and the controller step, measured alone."""
    cfg = resolve(cfg_path)
    rig = make_rig(cfg.rig, seed=0, period_ns=100_000)
    rig.open()
    m = Measurement()
    t0 = time.perf_counter_ns()
    for k in range(n):
        rig.read(k * 100_000, m)
        rig.write(1.0)
    rig_ns = (time.perf_counter_ns() - t0) / n
    from puncture_rt.controllers import make_controller

    ctl = make_controller(controller, cfg.run.gains, cfg.run.impedance)
    t0 = time.perf_counter_ns()
    for k in range(n):
        ctl.step(1.0 + 1e-3 * (k % 7), 2.0, 1.1, 0.0, 0.0, 3.0)
    ctl_ns = (time.perf_counter_ns() - t0) / n
    return {"rig_read_write_ns": rig_ns, "controller_step_ns": ctl_ns}


def main() -> int:
    """Run the benchmark and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper-cosine.toml")
    ap.add_argument("--controller", default="aretdic_i", choices=[c.value for c in ControllerName])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    cfg = resolve(args.config)
    name = ControllerName(args.controller)
    sim_s = cfg.run.scenario.duration_s
    with_rec: list[float] = []
    without: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            r = simulate(cfg, controller=name, out_path=Path(tmp) / f"b{i}.mcap", keep_samples=False)
            with_rec.append(sim_s / r.wall_s)
            r = simulate(cfg, controller=name, out_path=None, keep_samples=False)
            without.append(sim_s / r.wall_s)
    ticks = round(sim_s * cfg.run.rate_hz)
    rf = statistics.median(with_rec)
    out = {
        "config": args.config, "controller": name.value, "simulated_s": sim_s, "ticks": ticks,
        "repeat": args.repeat,
        "realtime_factor_recording_median": rf,
        "realtime_factor_no_recording_median": statistics.median(without),
        "us_per_tick_recording": 1e6 * sim_s / rf / ticks,
        "target_realtime_factor": 20.0,
        "target_met": rf >= 20.0,
        "parts_us": {k.replace("_ns", "_us"): v / 1000 for k, v in _parts(args.config, name, 50_000).items()},
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Cost of one controller step, per controller: median and p99, as JSON.

Each controller is stepped on realistic inputs (a cosine trajectory with noise), and each
step (with the ``applied`` feedback) is timed on its own with ``perf_counter_ns``. The
timer's own cost, measured in the same run, is subtracted. The controllers take turns in
rounds of --batch steps, so they share the machine's noise. Target: a median of at most
5 µs.

    .venv/bin/python scripts/bench_controllers.py --rounds 200
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import random
import sys
import time

import numpy as np

from puncture_rt.config.controller import ControllerName
from puncture_rt.config.run import RunConfig
from puncture_rt.blocks.controllers import make_controller


def main() -> int:
    """Run the benchmark and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=200, help="batches per controller")
    ap.add_argument("--batch", type=int, default=500, help="steps per batch")
    args = ap.parse_args()
    cfg = RunConfig()
    rnd = random.Random(0)
    n = args.batch
    # inputs as the loop would feed them: cosine references, noisy measurements
    inputs = []
    for k in range(n):
        t = k * 1e-4
        fd = 250.0 - 250.0 * math.cos(math.pi * t)
        xd = 50.0 - 50.0 * math.cos(math.pi * t)
        inputs.append((xd + rnd.gauss(0, 0.02), fd + rnd.gauss(0, 0.5), xd, 50 * math.pi * math.sin(math.pi * t),
                       50 * math.pi**2 * math.cos(math.pi * t), fd))
    ctls = {c: make_controller(c, cfg.gains, cfg.impedance) for c in ControllerName}
    per_step: dict[ControllerName, list[int]] = {c: [] for c in ControllerName}
    clock = time.perf_counter_ns
    empty = []
    for _ in range(10_000):
        t0 = clock()
        empty.append(clock() - t0)
    timer_ns = float(np.median(empty))
    gc.collect()
    gc.disable()  # as in the real-time loop
    try:
        for _ in range(args.rounds):
            for c, ctl in ctls.items():
                step = ctl.step
                applied = ctl.applied
                rec = per_step[c].append
                for x, f, xd, xdd, xddd, fd in inputs:
                    t0 = clock()
                    out = step(x, f, xd, xdd, xddd, fd)
                    applied(out.u_V)
                    rec(clock() - t0)
    finally:
        gc.enable()
    result = {}
    for c, v in per_step.items():
        a = (np.asarray(v, dtype=np.float64) - timer_ns) / 1000.0
        result[c.value] = {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
                           "max_us": float(a.max()), "steps": len(v)}
    print(json.dumps({"note": "one step incl. applied(), each timed alone, timer cost subtracted",
                      "timer_cost_ns": timer_ns, "target_median_us": 5.0,
                      "target_met": all(r["median_us"] <= 5.0 for r in result.values()),
                      "controllers": result}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""What the controller registry's dispatch costs a lockstep tick: the package's tick against one without it.

The package's tick calls a law through :func:`~puncture_rt.blocks.controllers.dispatch.law_step`,
inlined: one compare of ``params[0]`` before the paper laws' kernel. This script runs the same
lockstep ``simulate`` (no recording) in that tick and in a twin of it linked straight to
``controller_step``/``controller_applied`` (:func:`puncture_rt.core.compile.jit.relink`, the
plugins' mechanism), alternating the two ``--repeat`` times in one process so that load on
the host falls on both alike, and prints the median µs per tick of each, wall and CPU time,
as JSON. Both ticks must record the same samples (checked).

Usage::

    .venv/bin/python scripts/bench_dispatch.py [--controller aretdic] [--duration 6] [--repeat 9]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Any

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--controller", default="aretdic")
    ap.add_argument("--duration", type=float, default=6.0, help="simulated s per run (default 6)")
    ap.add_argument("--repeat", type=int, default=9, help="alternations (median; default 9)")
    args = ap.parse_args()

    from puncture_rt.blocks.controllers.kernel import controller_applied, controller_step
    from puncture_rt.config.loading import resolve
    from puncture_rt.core.compile import jit
    from puncture_rt.run.clocks.lockstep import simulate
    from puncture_rt.tick import compose
    from puncture_rt.tick.kernel import BUILTIN

    direct = compose.TickKernels(*jit.relink(BUILTIN, {"law_step": controller_step, "law_applied": controller_applied}))
    cfg = resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false"])
    real = compose.tick_kernels
    ticks = round(args.duration / cfg.run.gains.dt_s)

    def once(kernels: Any) -> tuple[float, float, np.ndarray]:
        compose.tick_kernels = lambda ctl: kernels  # type: ignore[assignment]
        try:
            w0, c0 = time.perf_counter(), time.process_time()
            res = simulate(cfg, controller=args.controller, duration_s=args.duration)
            w, c = time.perf_counter() - w0, time.process_time() - c0
        finally:
            compose.tick_kernels = real
        return w / ticks * 1e6, c / ticks * 1e6, res.samples

    _, _, a = once(BUILTIN)          # warm-up: compile (the twin is not cached) and load
    _, _, b = once(direct)
    same = all(np.array_equal(a[n], b[n]) for n in a.dtype.names or ())
    rows: dict[str, list[tuple[float, float]]] = {"dispatch": [], "direct": []}
    for _ in range(args.repeat):
        for name, k in (("dispatch", BUILTIN), ("direct", direct)):
            w, c, _s = once(k)
            rows[name].append((w, c))
    out = {"command": " ".join(["scripts/bench_dispatch.py", *sys.argv[1:]]), "controller": args.controller,
           "ticks": ticks, "repeat": args.repeat, "loadavg_1min": os.getloadavg()[0], "jit": jit.describe(),
           "samples_identical": same,
           **{f"{n}_us_per_tick_median": {"wall": statistics.median(w for w, _ in r),
                                          "cpu": statistics.median(c for _, c in r)} for n, r in rows.items()}}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Each law's sensitivity to each disturbance rig (issue 19, item 5), as JSON.

Every controller with the paper's gains runs the paper's cosine (configs/paper-cosine.toml,
6 s, lockstep) on the default rig and on each ``hal/sim-dist-*``, ``hal/sim-load-*``,
``hal/sim-hysteresis-wide`` and ``hal/sim-membrane-*`` rig; for each it prints force RMSE and
MAX (µN), the chatter (rms of u above 500 Hz past the first 20 % of the run, V), the
supervisor's verdict and the ratios to the same law's undisturbed run. The same rows are the
"Disturbances" table of docs/reproduction.md (``puncture-rt reproduce``).

    nice .venv/bin/python scripts/disturbance_study.py --seeds 3 > disturbances.json
    nice .venv/bin/python scripts/disturbance_study.py --scales 10,30,100   # magnitude sweep

``--scales`` also runs the stage-force, gain-drift and friction rigs with their magnitude
multiplied by each factor (a sensitivity, not a rig to ship); a factor that puts a value out
of its valid range (a gain drift of ±50 % or more) is listed under ``skipped``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from puncture_rt.apps.reproduction.driver import ReproduceOptions, build_jobs, run_jobs
from puncture_rt.apps.reproduction.jobs import DISTURBANCE_MAGNITUDE, Job, load_job_config
from puncture_rt.apps.reproduction.report import disturbance_rows
from puncture_rt.config._base import read_toml
from puncture_rt.core.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent


def _scaled(jobs: list[Job], scales: list[float]) -> tuple[list[Job], list[str]]:
    """The jobs of the magnitude sweep, and the (disturbance, scale) pairs out of range."""
    out: list[Job] = []
    skipped: list[str] = []
    for j in jobs:
        keys = DISTURBANCE_MAGNITUDE.get(j.label("disturbance"))
        if not keys or j.rig_file is None:
            continue
        base = read_toml(ROOT / j.rig_file)
        for f in scales:
            sets = []
            for key in keys:
                v: object = base
                for part in key.split("."):
                    v = v[part]  # type: ignore[index]
                sets.append(f"{key}={float(v) * f!r}")  # type: ignore[arg-type]
            job = dataclasses.replace(j, labels=(("disturbance", j.label("disturbance")), ("scale", f)),
                                      rig_sets=tuple(sets))
            try:
                load_job_config(job, ROOT)
            except ConfigError:
                tag = f"{j.label('disturbance')} x{f:g}"
                if tag not in skipped:
                    skipped.append(tag)
                continue
            out.append(job)
    return out, skipped


def main() -> int:
    """Run the study and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0 … N−1 (they redraw the sensor noise only)")
    ap.add_argument("--workers", type=int, default=None, help="process-pool size (default: all cores)")
    ap.add_argument("--scales", default="", help="comma-separated magnitude factors, e.g. 10,30,100")
    args = ap.parse_args()
    jobs = build_jobs(ReproduceOptions(root=ROOT, seeds=args.seeds, only=("disturbances",)))
    scales = [float(x) for x in args.scales.split(",") if x.strip()]
    scaled, skipped = _scaled(jobs, scales)
    jobs += scaled
    t0 = time.perf_counter()
    results = run_jobs(jobs, ROOT, workers=args.workers)
    print(json.dumps({"trajectory": "cosine", "gains": "paper", "seeds": args.seeds, "runs": len(results),
                      "wall_s": time.perf_counter() - t0, "skipped": skipped,
                      "rows": disturbance_rows(results)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

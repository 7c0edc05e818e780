#!/usr/bin/env python3
"""Each law's sensitivity to each disturbance rig (issue 19, item 5), as JSON.

Every controller with the paper's gains runs the paper's cosine (configs/paper-cosine.toml,
6 s, lockstep) on the default rig and on each ``hal/sim-dist-*``, ``hal/sim-load-*``,
``hal/sim-hysteresis-wide`` and ``hal/sim-membrane-*`` rig; for each it prints force RMSE and
MAX (µN), the chatter (rms of u above 500 Hz past the first 20 % of the run, V), the
supervisor's verdict and the ratios to the same law's undisturbed run. The same rows are the
"Disturbances" table of docs/reproduction.md (``puncture-rt reproduce``).

    nice .venv/bin/python scripts/disturbance_study.py --seeds 3 > disturbances.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from puncture_rt.apps.reproduction.driver import ReproduceOptions, build_jobs, run_jobs
from puncture_rt.apps.reproduction.report import disturbance_rows

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    """Run the study and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0 … N−1 (they redraw the sensor noise only)")
    ap.add_argument("--workers", type=int, default=None, help="process-pool size (default: all cores)")
    args = ap.parse_args()
    jobs = build_jobs(ReproduceOptions(root=ROOT, seeds=args.seeds, only=("disturbances",)))
    t0 = time.perf_counter()
    results = run_jobs(jobs, ROOT, workers=args.workers)
    print(json.dumps({"trajectory": "cosine", "gains": "paper", "seeds": args.seeds, "runs": len(results),
                      "wall_s": time.perf_counter() - t0, "rows": disturbance_rows(results)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

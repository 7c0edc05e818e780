#!/usr/bin/env python3
"""Measure the paper's tables and figures on the simulated rig, beside the paper's values.

Regenerates docs/reproduction.md and docs/figures/*.png (the same as `puncture-rt
reproduce`) and prints the report as JSON. Every number comes from a lockstep run of a
shipped config, on the default rig and on the stiff one, over several seeds; none is
tuned to match the paper. Runs go over a local process pool.

    .venv/bin/python scripts/reproduce.py                       # everything, 3 seeds
    .venv/bin/python scripts/reproduce.py --only puncture --seeds 3
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from puncture_rt.apps.reproduction import ReproduceOptions, reproduce
from puncture_rt.apps.reproduction.jobs import FIGURES

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    """Run the reproduction and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", choices=FIGURES, help="one figure (repeatable)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--docs", type=Path, default=None, help="output folder (default: docs/)")
    ap.add_argument("--no-readme", action="store_true", help="leave the README's demo block alone")
    ap.add_argument("--session-length", type=float, default=3600.0, help="length of each session run, s")
    args = ap.parse_args()
    only = tuple(args.only or ())
    rep = reproduce(ReproduceOptions(root=ROOT, seeds=args.seeds, only=only, workers=args.workers,
                                     docs=args.docs, figures=not args.no_figures,
                                     readme=not (only or args.no_readme), session_s=args.session_length),
                    progress=lambda n, tot: print(f"{n}/{tot}", file=sys.stderr, end="\r", flush=True))
    print(json.dumps(rep, indent=2, ensure_ascii=False, allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())

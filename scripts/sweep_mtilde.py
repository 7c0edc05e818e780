#!/usr/bin/env python3
"""Stability of each controller against M̃/M on the simulated rig (the Note 4 M̃ step).

For each controller and each M̃ (as a ratio of the rig's true M = m/T_em) this runs the
cosine scenario in lockstep and prints JSON: force RMSE/MAX, whether the supervisor
tripped, and how many ticks hit the voltage/slew limits. It is the evidence behind the
ARETDIC finding in docs/controllers.md.

    .venv/bin/python scripts/sweep_mtilde.py --duration 2 --ratios 0.25,0.5,0.75,1.0,1.061 --rig hal/sim-stiff.toml
"""

from __future__ import annotations

import argparse
import json
import sys

from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.run.clocks.lockstep import simulate


def main() -> int:
    """Run the sweep and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper-cosine.toml")
    ap.add_argument("--rig", default=None, help="rig file (default: the config's)")
    ap.add_argument("--duration", type=float, default=2.0, help="seconds per run")
    ap.add_argument("--ratios", default="0.25,0.5,0.75,0.9,1.0,1.061", help="M̃/M values")
    ap.add_argument("--controllers", default=",".join(c.value for c in ControllerName))
    args = ap.parse_args()
    base = resolve(args.config, rig_path=args.rig)
    assert base.rig.sim is not None
    M = base.rig.sim.stage.M_true()
    rows = []
    for name in args.controllers.split(","):
        for ratio in (float(r) for r in args.ratios.split(",")):
            cfg = resolve(args.config, rig_path=args.rig, overrides=[f"gains.M_tilde={ratio * M!r}"])
            res = simulate(cfg, controller=ControllerName(name), duration_s=args.duration)
            sm = res.summary
            o = sm.overall
            rows.append({
                "controller": name, "M_tilde_over_M": ratio, "M_tilde": ratio * M,
                "force_rmse_uN": o.force.rmse_uN if o else None, "force_max_uN": o.force.max_uN if o else None,
                "position_rmse_um": o.position.rmse_um if o else None,
                "fault": sm.fault.check if sm.fault else None,
                "limited_ticks": sm.limited_ticks,
            })
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(json.dumps({"config": args.config, "duration_s": args.duration, "M_true": M,
                      "paper_M_tilde": 0.105e-5, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

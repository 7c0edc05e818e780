#!/usr/bin/env python3
"""What a lockstep tick's pieces cost on their own, in compiled code: the floor under the speed targets.

Issue 9 asks for lockstep runs at ≥ 1000× real time and sweeps at ≥ 2000 simulated s
per wall s on 2 cores. At the 10 kHz control rate both come to about 0.1 µs of compute
per tick and core. This script measures, on numba's JIT (the ahead-of-time module holds
the same code, but a JIT loop cannot call its exports), each piece of the tick alone,
driven by the inputs it sees in the real 6 s paper-cosine run:

* ``plant``: the simulated rig's mechanics (:func:`~puncture_rt.hal.sim.physics.plant_run`,
  its substeps per tick: amplifier, Bouc–Wen hysteresis, the exact ZOH stage and the
  Hunt–Crossley contact), fed the voltages the run applied;
* ``controller``: :func:`~puncture_rt.blocks.controllers.kernel.controller_step` and
  :func:`~puncture_rt.blocks.controllers.kernel.controller_applied`, fed the run's measured
  and desired force and position;
* ``references``: the two :func:`~puncture_rt.blocks.references.trajectory.trajectory_at` calls
  of a tick (position and force);
* ``tick``: the whole lockstep tick, from ``simulate()``'s own loop time
  (``SimResult.wall_s`` ÷ ticks, no recording).

Each figure is the median ns per tick of ``--repeat`` passes over the run's 60 000
ticks. ``budget_ns`` is what 1000× real time leaves per tick. Nothing here is a target;
it is the evidence for what the targets need.

Usage::

    .venv/bin/python scripts/bench_floor.py
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

os.environ["PUNCTURE_RT_AOT"] = "0"  # the driver loops below are JIT code, which calls JIT kernels only

import numba  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(REPO / "configs" / "paper-cosine.toml"))
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()

    from puncture_rt.core.compile import jit
    from puncture_rt.config.loading import resolve
    from puncture_rt.blocks.controllers.kernel import controller_applied, controller_step
    from puncture_rt.blocks.controllers.laws import make_controller
    from puncture_rt.hal.sim.daq import SimDaq
    from puncture_rt.hal.sim.physics import plant_run, plant_set_input
    from puncture_rt.hal.sim.slots import P_GAIN
    from puncture_rt.run.clocks.lockstep import simulate
    from puncture_rt.blocks.references.sequence import PhaseSequence
    from puncture_rt.blocks.references.trajectory import trajectory_at

    if not jit.ENABLED:
        print(json.dumps({"error": "numba's JIT is off (PUNCTURE_RT_JIT=0 or numba missing)"}))
        return 1
    cfg = resolve(args.config)
    run = simulate(cfg)  # the inputs every piece is fed, and the warm-up of the whole tick
    s = run.samples
    ticks = int(s.shape[0])

    daq = SimDaq(cfg.rig, period_ns=round(cfg.run.gains.dt_s * 1e9), seed=0)
    pst, ppr = daq.physics.state, daq.physics.params
    if cfg.rig.sim is None:
        print(json.dumps({"error": f"{args.config}: its rig has no [sim] table"}))
        return 2
    n_sub = int(cfg.rig.sim.substeps)
    u_daq = np.ascontiguousarray(s["u_v"], dtype=np.float64) / float(ppr[P_GAIN])

    seqn = PhaseSequence(cfg.run.scenario, cfg.run.impedance)
    ph0 = seqn.phases[0]
    refs = (int(ph0.position.kind), ph0.position.params, int(ph0.force.kind), ph0.force.params)
    ctl = make_controller(cfg.run.controller, cfg.run.gains, ph0.impedance)
    cst, cpr = ctl.state, ctl.params
    x = np.ascontiguousarray(s["x_um"], dtype=np.float64)
    f = np.ascontiguousarray(s["f_un"], dtype=np.float64)
    xr = np.ascontiguousarray(s["x_ref_um"], dtype=np.float64)
    fr = np.ascontiguousarray(s["f_ref_un"], dtype=np.float64)
    applied = np.ascontiguousarray(s["u_v"], dtype=np.float64)

    @numba.njit(cache=False)
    def plant_loop(pst: Any, ppr: Any, u: Any, n_sub: int) -> float:
        for i in range(u.shape[0]):
            plant_set_input(pst, ppr, u[i])
            plant_run(pst, ppr, n_sub)
        return pst[0]

    @numba.njit(cache=False)
    def controller_loop(cst: Any, cpr: Any, x: Any, f: Any, xr: Any, fr: Any, applied: Any) -> float:
        acc = 0.0
        for i in range(x.shape[0]):
            acc += controller_step(cst, cpr, x[i], f[i], xr[i], 0.0, 0.0, fr[i])
            controller_applied(cst, cpr, applied[i])
        return acc

    @numba.njit(cache=False)
    def reference_loop(pk: int, ppr_: Any, fk: int, fpr: Any, n: int, dt: float) -> float:
        acc = 0.0
        for i in range(n):
            a, b, c = trajectory_at(pk, ppr_, i * dt)
            d, _e, _g = trajectory_at(fk, fpr, i * dt)
            acc += a + b + c + d
        return acc

    def timed(fn: Any, *a: Any) -> float:
        t0 = time.perf_counter_ns()
        fn(*a)
        return (time.perf_counter_ns() - t0) / ticks

    parts: dict[str, list[float]] = {"plant": [], "controller": [], "references": [], "tick": []}
    snap_p, snap_c = pst.copy(), cst.copy()
    timed(plant_loop, pst, ppr, u_daq[:10], n_sub)
    timed(controller_loop, cst, cpr, x[:10], f[:10], xr[:10], fr[:10], applied[:10])
    timed(reference_loop, *refs, 10, cfg.run.gains.dt_s)
    for _ in range(args.repeat):
        pst[:] = snap_p
        cst[:] = snap_c
        parts["plant"].append(timed(plant_loop, pst, ppr, u_daq, n_sub))
        parts["controller"].append(timed(controller_loop, cst, cpr, x, f, xr, fr, applied))
        parts["references"].append(timed(reference_loop, *refs, ticks, cfg.run.gains.dt_s))
        r = simulate(cfg, keep_samples=False)
        parts["tick"].append(1e9 * r.wall_s / r.summary.ticks)
    med = {k: statistics.median(v) for k, v in parts.items()}
    budget = 1e9 * cfg.run.gains.dt_s / 1000.0
    out = {
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "config": args.config, "controller": str(cfg.run.controller), "ticks": ticks,
        "plant_substeps_per_tick": n_sub,
        "loadavg_1min": os.getloadavg()[0], "numba": numba.__version__, "repeat": args.repeat,
        "ns_per_tick_median": med, "ns_per_tick_all": parts,
        "budget_ns_for_1000x": budget,
        "plant_share_of_budget": med["plant"] / budget,
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

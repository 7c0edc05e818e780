#!/usr/bin/env python3
"""How many times faster than real time a 6 s lockstep run goes, recording included.

Prints JSON: the median over --repeat runs of the real-time factor (simulated s per
wall s) with MCAP recording on and off, and where the time of one tick goes (the loop
body's parts, timed separately in the same process).

    .venv/bin/python scripts/bench_sim.py --repeat 5

``--throughput`` adds the sweep throughput: a batch of ``--runs`` whole paper-scenario
runs without recording on the sweep's process pool (``--workers``, default 2), in
simulated seconds per wall-clock second (issue 9 aims at ≥ 2000 on 2 cores). It is
measured twice: from a cold pool (worker start-up and imports included, what a
``puncture-rt sweep`` of that size sees) and on a pool already warm.
``--no-lockstep`` skips the single-run part; ``--markdown`` also prints the README row.
"""

from __future__ import annotations

import argparse
import json
import os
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
from puncture_rt.sweep.runner import Outcome, Task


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


THROUGHPUT_TARGET = 2000.0


def _timed_task(task: Task) -> tuple[Outcome, float]:
    """run_task plus the CPU time it took in its worker, s."""
    from puncture_rt.sweep.runner import run_task

    c0 = time.process_time()
    o = run_task(task)
    return o, time.process_time() - c0


def _throughput(cfg_path: str, controller: ControllerName, runs: int, workers: int) -> dict[str, object]:
    """Simulated s per wall s of ``runs`` whole runs (no recording) on a warm pool of ``workers``.

    The pool is the sweep runner's executor, warmed first by one very short task per worker
    (process start and imports, reported as ``pool_start_s``). Beside the wall figure, the
    CPU time of each run gives the figure an idle machine would show: simulated s per CPU s
    times the workers (``cpu_bound_estimate``), since this machine is shared.
    """
    from concurrent.futures import ProcessPoolExecutor

    cfg = resolve(cfg_path)
    run, rig = cfg.run.model_dump(mode="json"), cfg.rig.model_dump(mode="json")
    tasks = [Task(run=run, rig=rig, seed=i, controller=controller.value, rig_source=cfg.rig_source, key=i)
             for i in range(runs)]
    warmup = [Task(run=run, rig=rig, seed=0, controller=controller.value, duration_s=0.01)] * workers
    load0 = os.getloadavg()[0]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        t0 = time.perf_counter()
        list(pool.map(_timed_task, warmup))
        start_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = list(pool.map(_timed_task, tasks))
        wall = time.perf_counter() - t0
    sim = sum(o.ran_s for o, _ in res)
    cpu = sum(c for _, c in res)
    faults = sorted({o.fault or o.error or "" for o, _ in res} - {""})
    rate = sim / wall
    return {"runs": runs, "workers": workers, "simulated_s_per_run": cfg.run.scenario.duration_s,
            "recording": False, "pool_start_s": start_s, "wall_s": wall, "simulated_s": sim,
            "sim_s_per_wall_s": rate, "cpu_s": cpu, "sim_s_per_cpu_s": sim / cpu if cpu > 0 else None,
            "cpu_bound_estimate_sim_s_per_wall_s": workers * sim / cpu if cpu > 0 else None,
            "loadavg_1min_start_end": [load0, os.getloadavg()[0]], "nproc": os.cpu_count(),
            "faults": faults, "target_sim_s_per_wall_s": THROUGHPUT_TARGET, "target_met": rate >= THROUGHPUT_TARGET}


def main() -> int:
    """Run the benchmark and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper-cosine.toml")
    ap.add_argument("--controller", default="aretdic_i", choices=[c.value for c in ControllerName])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--throughput", action="store_true", help="also measure the sweep throughput")
    ap.add_argument("--runs", type=int, default=4, help="runs in the throughput batch (default 4)")
    ap.add_argument("--workers", type=int, default=2, help="pool size for the throughput batch (default 2)")
    ap.add_argument("--no-lockstep", action="store_true", help="skip the single-run lockstep part")
    ap.add_argument("--markdown", action="store_true", help="also print the README table rows (on stderr)")
    args = ap.parse_args()
    name = ControllerName(args.controller)
    out: dict[str, object] = {"config": args.config, "controller": name.value}
    if not args.no_lockstep:
        out.update(_lockstep(args.config, name, args.repeat))
    if args.throughput:
        out["throughput"] = _throughput(args.config, name, args.runs, args.workers)
    print(json.dumps(out, indent=2))
    if args.markdown and args.throughput:
        t = out["throughput"]
        assert isinstance(t, dict)
        met = "met" if t["target_met"] else "**not met**"
        print(f"| sweep throughput, {t['runs']} whole {args.config.rsplit('/', 1)[-1]} runs ({name.value}), "
              f"no recording, {t['workers']} workers | {t['sim_s_per_wall_s']:.2f} simulated s per wall s "
              f"(load average {t['loadavg_1min_start_end'][0]:.1f} on {t['nproc']} cores); "
              f"{t['cpu_bound_estimate_sim_s_per_wall_s']:.1f} with a core per worker (from CPU time); "
              f"target ≥ 2000, {met}: interpreted, the compiled path is not in yet | "
              f"`.venv/bin/python scripts/bench_sim.py --throughput --no-lockstep --runs {t['runs']} "
              f"--workers {t['workers']} --markdown` |", file=sys.stderr)
    return 0


def _lockstep(cfg_path: str, name: ControllerName, repeat: int) -> dict[str, object]:
    """Real-time factor of one lockstep run, recording on and off, and the tick's parts."""
    cfg = resolve(cfg_path)
    sim_s = cfg.run.scenario.duration_s
    with_rec: list[float] = []
    without: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeat):
            r = simulate(cfg, controller=name, out_path=Path(tmp) / f"b{i}.mcap", keep_samples=False)
            with_rec.append(sim_s / r.wall_s)
            r = simulate(cfg, controller=name, out_path=None, keep_samples=False)
            without.append(sim_s / r.wall_s)
    ticks = round(sim_s * cfg.run.rate_hz)
    rf = statistics.median(with_rec)
    return {
        "simulated_s": sim_s, "ticks": ticks,
        "repeat": repeat,
        "realtime_factor_recording_median": rf,
        "realtime_factor_no_recording_median": statistics.median(without),
        "us_per_tick_recording": 1e6 * sim_s / rf / ticks,
        "target_realtime_factor": 20.0,
        "target_met": rf >= 20.0,
        "parts_us": {k.replace("_ns", "_us"): v / 1000 for k, v in _parts(cfg_path, name, 50_000).items()},
    }


if __name__ == "__main__":
    sys.exit(main())

"""Host stalls replayed in lockstep: does the run survive bursts of 1–2.5 ms stalls? (JSON)

The method of docs/realtime.md: the tick times a stalling host produced are fed to the
same loop body under the lockstep clock (:class:`~puncture_rt.run.clocks.lockstep.ReplayClock`),
on the simulated rig, which advances its physics by the time that passed, holding the
last voltage. Each run is made twice, side by side: with ``loop.gap_policy = "off"``
(the controller is fed as if Δt were constant: the behaviour before the gap policy) and
with ``"hold"`` (Controller.on_gap: hold Ĥ, re-prime the derivative histories).

Schedules:

* ``--trials N`` (default): N synthetic bursts, one per run, at a random time; each burst
  is ``--stalls`` (4) host stalls of U(``--min-ms``, ``--max-ms``) = U(1, 2.5) ms at
  random ticks within 8 ticks: the pattern that destabilized a recorded run;
* ``--recording FILE.mcap``: the tick times of a recorded ``run`` (its ``t_ns``,
  ``lateness_ns`` and the deadlines skipped between ticks).

The missed-deadline watchdog is set to ``--watchdog-ms`` (default 12 ms: 120 periods at
10 kHz, more than a whole burst of back-to-back stalls) so that the controller, not the
watchdog, is what is measured; every other supervisor limit is the run file's (the
1.5 mN force limit, the sensors' ranges).

Usage::

    .venv/bin/python scripts/stall_replay.py [--trials 20] [--controllers artdic aretdic_i]
        [--rate 10000] [--duration 1.5] [--seed 1] [--recording run.mcap] [--config FILE]
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
POLICIES = ("off", "hold")


def burst_schedules(n: int, *, rate_hz: float, duration_s: float, stalls: int, min_ms: float, max_ms: float,
                    seed: int) -> list[dict[int, int]]:
    """``n`` bursts ``{tick: stall_ns}``, one per run, at a random tick in the middle of the run."""
    rng = random.Random(seed)
    period_s = 1.0 / rate_hz
    out = []
    for _ in range(n):
        i0 = round(rng.uniform(0.3, max(0.31, duration_s - 0.5)) / period_s)
        offsets = sorted(rng.sample(range(8), stalls))
        out.append({i0 + o: round(rng.uniform(min_ms, max_ms) * 1e6) for o in offsets})
    return out


def one_run(cfg_path: Path, controller: str, policy: str, rate_hz: float, duration_s: float, watchdog: int,
            schedule: Any, burst_t_s: float | None) -> dict[str, Any]:
    """Simulate one run on ``schedule`` (a list of TickTime) with ``policy``; its outcome."""
    from puncture_rt.analysis.metrics import running_samples
    from puncture_rt.config.controller import ControllerName
    from puncture_rt.config.loading import resolve
    from puncture_rt.run.clocks.lockstep import simulate

    cfg = resolve(cfg_path, overrides=["telemetry.enabled=false", f"loop.gap_policy={policy}",
                                       f"gains.dt_s={1.0 / rate_hz!r}", f"supervisor.missed_deadlines_max={watchdog}"])
    res = simulate(cfg, controller=ControllerName(controller), duration_s=duration_s, tick_schedule=schedule)
    s = res.summary
    rs = running_samples(res.samples)
    after = rs[rs["t_s"] > burst_t_s + 0.05] if burst_t_s is not None else rs
    e = after["f_un"] - after["f_ref_un"]
    return {"final_state": s.final_state, "fault": s.fault.check if s.fault else None,
            "fault_t_s": s.fault.t_ns * 1e-9 if s.fault else None, "missed_periods": s.missed_periods,
            "gap_ticks": s.gap_ticks,
            "force_rmse_after_uN": float(np.sqrt(np.mean(e * e))) if len(e) else None}


def _stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    survived = [r for r in rows if r["final_state"] == "finished"]
    faults: dict[str, int] = {}
    for r in rows:
        if r["fault"]:
            faults[r["fault"]] = faults.get(r["fault"], 0) + 1
    rmse = [r["force_rmse_after_uN"] for r in survived if r["force_rmse_after_uN"] is not None]
    return {"runs": len(rows), "survived": len(survived), "faults": faults,
            "median_force_rmse_after_burst_uN": statistics.median(rmse) if rmse else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", type=Path, default=REPO / "configs" / "paper-cosine.toml", help="run file")
    ap.add_argument("--controllers", nargs="+", default=["artdic", "aretdic_i"], help="controllers to compare")
    ap.add_argument("--rate", type=float, default=10_000.0, help="loop rate, Hz (default 10 kHz)")
    ap.add_argument("--duration", type=float, default=1.5, help="scenario length per run, s (default 1.5)")
    ap.add_argument("--trials", type=int, default=20, help="synthetic bursts (one per run; default 20)")
    ap.add_argument("--stalls", type=int, default=4, help="stalls per burst (within 8 ticks; default 4)")
    ap.add_argument("--min-ms", type=float, default=1.0, help="shortest stall, ms (default 1)")
    ap.add_argument("--max-ms", type=float, default=2.5, help="longest stall, ms (default 2.5)")
    ap.add_argument("--watchdog-ms", type=float, default=12.0,
                    help="missed-deadline watchdog, ms of consecutive misses (default 12)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the burst times and lengths")
    ap.add_argument("--recording", type=Path, default=None, help="replay this recording's tick times instead")
    args = ap.parse_args(argv)
    if not 1 <= args.stalls <= 8:
        ap.error("--stalls must be 1..8")

    from puncture_rt.run.clocks.lockstep import stall_schedule, tick_times

    period_ns = round(1e9 / args.rate)
    watchdog = max(1, round(args.watchdog_ms * 1e-3 * args.rate))
    n_ticks = round(args.duration * args.rate) + 10
    runs: list[tuple[Any, float | None, dict[str, Any]]] = []
    if args.recording is not None:
        from puncture_rt.recording.reader import read_recording

        rec = read_recording(args.recording)
        sched = tick_times(rec.samples, period_ns)
        runs.append((sched, None, {"recording": str(args.recording), "ticks": len(sched),
                                   "missed_periods": sum(t.missed for t in sched)}))
    else:
        for b in burst_schedules(args.trials, rate_hz=args.rate, duration_s=args.duration, stalls=args.stalls,
                                 min_ms=args.min_ms, max_ms=args.max_ms, seed=args.seed):
            t_s = min(b) / args.rate
            runs.append((stall_schedule(period_ns, n_ticks, b), t_s,
                         {"burst_t_s": t_s, "stalls_ms": [b[k] / 1e6 for k in sorted(b)],
                          "stall_ticks": [k - min(b) for k in sorted(b)]}))

    results: dict[str, Any] = {}
    for ctl in args.controllers:
        per: dict[str, list[dict[str, Any]]] = {p: [] for p in POLICIES}
        trials = []
        for sched, t_s, info in runs:
            row = dict(info)
            for p in POLICIES:
                r = one_run(args.config, ctl, p, args.rate, args.duration, watchdog, sched, t_s)
                per[p].append(r)
                row[p] = r
            trials.append(row)
            print(f"{ctl}: " + "  ".join(f"{p} {row[p]['final_state']}" for p in POLICIES), file=sys.stderr)
        results[ctl] = {"before_gap_policy_off": _stats(per["off"]), "after_gap_policy_hold": _stats(per["hold"]),
                        "trials": trials}
    print(json.dumps({"method": "recorded tick times replayed in lockstep" if args.recording else
                      "synthetic stall bursts replayed in lockstep",
                      "config": str(args.config.relative_to(REPO) if args.config.is_relative_to(REPO) else args.config),
                      "rate_hz": args.rate, "duration_s": args.duration, "watchdog_periods": watchdog,
                      "stalls_per_burst": args.stalls, "stall_ms": [args.min_ms, args.max_ms], "seed": args.seed,
                      "controllers": results}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

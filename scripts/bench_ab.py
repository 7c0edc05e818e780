#!/usr/bin/env python3
"""Lockstep speed of this tree against another checkout, side by side in one run.

Issue 18's "no slower" compares the code before and after a change in one run of the bench
scripts. This script runs ``scripts/bench_sim.py --child lockstep`` of each tree (``--ref``,
for example a ``git worktree`` of the commit before, and this one) in child processes that
alternate A, B, A, B, ... for ``--rounds``, every child pinned to the same CPU (``--cpu``):
on this 2-vCPU host a process's speed depends on which CPU it lands on (seen as a
bimodal spread across processes), so an unpinned A/B compares CPUs as much as code.

Each child runs bench_sim's lockstep part (6 s paper cosine, with and without MCAP
recording, whole ``simulate()`` and loop only; ``--repeat`` runs each). Printed as JSON:
per tree, the median and the best of all its runs per mode, and ``ratio`` = this tree ÷
ref (a ratio < 1 is slower). The 1-min load average before and after says how quiet it was.

    .venv/bin/python scripts/bench_ab.py --ref ../wt/base --rounds 4 [--also ../wt/other ...]

``--also`` adds checkouts to the same rounds (A, B, C, A, B, C, ...): ``ratio_vs_ref`` gives each
tree's median ÷ ref's, so a change can be split into its parts side by side. ``--aot`` runs
each tree on its ahead-of-time kernels (each checkout must have built them: ``tasks.py aot``;
a child whose module is stale runs on the JIT, and says so in its JSON's ``path``), and
``--cpu -1`` leaves the children unpinned, for a change that uses the second CPU.
``--loop S`` adds, per tree and round, ``run``'s tick at 10 kHz for S seconds (bench_loop.py's
child, without the real-time setup): ``run_tick_ratio_vs_ref`` is ref's median ÷ the tree's.
The loop's tick timer keeps a histogram of 0.25 µs bins, so a median of ~1.25 µs moves in
steps of a fifth: read a ratio of 1.0 as "within one bin".
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
MODES = ("no_recording", "no_recording_loop_only", "recording", "recording_loop_only")


def _run_child(tree: Path, cpu: int, aot: bool, script: str, args: list[str]) -> str:
    """``tree``'s ``scripts/<script> ARGS`` on its own src/, pinned to ``cpu`` (-1: not pinned): its stdout."""
    env = {**os.environ, "PYTHONPATH": str(tree / "src"), "PUNCTURE_RT_AOT": "1" if aot else "0",
           "PUNCTURE_RT_JIT": "1"}
    pin = [] if cpu < 0 else ["taskset", "-c", str(cpu)]
    proc = subprocess.run([*pin, sys.executable, str(tree / "scripts" / script), *args], capture_output=True,
                          text=True, env=env, cwd=tree, timeout=900)
    if proc.returncode != 0:
        raise SystemExit(f"bench_ab: {tree}: {script} child failed: "
                         f"{(proc.stderr.strip().splitlines() or ['no output'])[-1]}")
    return proc.stdout


def _child(tree: Path, cpu: int, repeat: int, aot: bool) -> tuple[dict[str, list[float]], str]:
    """One bench_sim lockstep child of ``tree``: its real-time factors per mode, and the path it ran on."""
    got = json.loads(_run_child(tree, cpu, aot, "bench_sim.py", [
        "--child", "lockstep", "--repeat", str(repeat), "--config", str(tree / "configs" / "paper-cosine.toml")]))
    runs: dict[str, list[float]] = got["realtime_factor_all"]
    return runs, str(got["jit"].get("aot") or "jit")


def _loop_child(tree: Path, cpu: int, aot: bool, duration_s: float) -> float:
    """One ``bench_loop.py --child-loop`` of ``tree`` at 10 kHz (no real-time setup): its tick compute median, µs."""
    out = _run_child(tree, cpu, aot, "bench_loop.py", ["--child-loop", "10000", "--duration", str(duration_s), "--no-rt"])
    got = json.loads(out.strip().splitlines()[-1])
    median = (got.get("tick_compute_us") or {}).get("median_us")
    if median is None:
        raise SystemExit(f"bench_ab: {tree}: bench_loop child measured no tick ({got.get('reason')})")
    return float(median)


def _summary(runs: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    return {m: {"median_x": round(statistics.median(runs[m]), 1), "best_x": round(max(runs[m]), 1),
                "runs": len(runs[m])} for m in MODES}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", type=Path, required=True, help="the other checkout (its src/ and scripts/bench_sim.py)")
    ap.add_argument("--also", type=Path, nargs="*", default=[],
                    help="more checkouts, run in the same rounds (each gets a ratio against --ref)")
    ap.add_argument("--rounds", type=int, default=4, help="A/B rounds (default 4)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per mode in each child (default 3)")
    ap.add_argument("--cpu", type=int, default=0,
                    help="the CPU every child is pinned to (default 0; -1: not pinned, so that the "
                         "recorder's writer thread may run on the other CPU)")
    ap.add_argument("--loop", type=float, default=0.0, metavar="SECONDS",
                    help="also, in each round, a `run` of SECONDS at 10 kHz per tree (bench_loop.py's child, "
                         "no real-time setup): the tick compute median, µs, lower is faster")
    ap.add_argument("--aot", action="store_true",
                    help="each tree on its ahead-of-time kernels (built in its src/; default: numba's JIT)")
    a = ap.parse_args(argv)
    if a.rounds < 1 or a.repeat < 1:
        print("bench_ab: --rounds and --repeat must be >= 1", file=sys.stderr)
        return 2
    ncpu = os.cpu_count() or 1
    if not -1 <= a.cpu < ncpu:
        print(f"bench_ab: --cpu {a.cpu}: this host has CPUs 0 … {ncpu - 1}", file=sys.stderr)
        return 2
    ref = a.ref.resolve()
    trees = {"this": REPO, "ref": ref, **{p.resolve().name: p.resolve() for p in a.also}}
    for tree in trees.values():
        if not (tree / "scripts" / "bench_sim.py").is_file() or not (tree / "src" / "puncture_rt").is_dir():
            print(f"bench_ab: {tree}: not a puncture-rt checkout (no scripts/bench_sim.py or src/puncture_rt)",
                  file=sys.stderr)
            return 2
    load0 = os.getloadavg()[0]
    runs: dict[str, dict[str, list[float]]] = {k: {m: [] for m in MODES} for k in trees}
    paths: dict[str, set[str]] = {k: set() for k in trees}
    ticks: dict[str, list[float]] = {k: [] for k in trees}
    for _ in range(a.rounds):
        for key, tree in trees.items():
            if a.loop > 0:
                ticks[key].append(_loop_child(tree, a.cpu, a.aot, a.loop))
            got, path = _child(tree, a.cpu, a.repeat, a.aot)
            paths[key].add(path)
            for m, v in got.items():
                if m in runs[key]:
                    runs[key][m] += v
    out: dict[str, Any] = {"this": str(REPO), "ref": str(ref), "cpu": a.cpu, "aot": a.aot, "rounds": a.rounds,
                           "repeat": a.repeat, "loadavg_1min_before": round(load0, 2),
                           "loadavg_1min_after": round(os.getloadavg()[0], 2),
                           "trees": {k: _summary(v) for k, v in runs.items()},
                           "paths": {k: sorted(v) for k, v in paths.items()}}
    s = out["trees"]
    out["ratio"] = {m: {"median": round(s["this"][m]["median_x"] / s["ref"][m]["median_x"], 3),
                        "best": round(s["this"][m]["best_x"] / s["ref"][m]["best_x"], 3)} for m in MODES}
    out["ratio_vs_ref"] = {k: {m: round(s[k][m]["median_x"] / s["ref"][m]["median_x"], 3) for m in MODES}
                           for k in trees if k != "ref"}
    if a.loop > 0:
        med = {k: statistics.median(v) for k, v in ticks.items()}
        out["run_tick_compute_median_us"] = {k: {"median_of_runs": round(med[k], 3), "runs": [round(x, 3) for x in v]}
                                             for k, v in ticks.items()}
        # a time, not a speed: ref ÷ this, so that < 1 is slower here too
        out["run_tick_ratio_vs_ref"] = {k: round(med["ref"] / med[k], 3) for k in trees if k != "ref"}
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python
"""Benchmark the fixed-rate loop on the simulated rig against a C loop of the same wait strategy and ``cyclictest``.

Runs ``puncture_rt.service.realtime.run`` for ``--duration`` s at each ``--rates`` (default
10, 20 and 50 kHz) and each wait strategy ``--strategies`` (``loop.scheduler``: ``other``,
SCHED_OTHER with a busy-wait on the pinned CPU; ``fifo``, SCHED_FIFO when permitted, whose
spin is capped at half a period while RT throttling is on) with recording on and the
best-effort real-time setup, once on the compiled path and once on the interpreted one
(``PUNCTURE_RT_JIT=0``), each in its own subprocess, right after one another; right after
them, on the same CPU and at the same period, the C anchor ``scripts/busywait.c`` (built
here with ``cc``) with the same strategy: the same clock (CLOCK_MONOTONIC), the same
absolute deadlines and start delay, the same sleep-then-spin split (``loop.busy_wait_ns``
and its cap), the same scheduling policy, priority, affinity and memory lock, the same
skip-and-count policy, and per tick a spin of our compiled tick's measured median (its
``work_ns``); and ``cyclictest`` (Debian package ``rt-tests``). It prints one JSON document: our
lateness p50/p99/p99.9/max, missed deadlines, per-part and per-tick compute time; the C
loop's missed fraction and lateness; cyclictest's percentiles from its histogram and the
fraction of its cycles late by a whole period; ``sched_rt_runtime_us``; and per rate and
strategy the ratios our missed fraction ÷ the C loop's (issue 23: ≤ 2) and our p99 lateness ÷ cyclictest's p99, for each
path. The tick compute time is the loop's own per-tick measurement (``parts.tick`` of
the run summary: from the tick's start to its return, every tick; the loop times the
tick alone unless ``--parts`` asks for the parts as well, whose stamps would then count
in it); issue 9 asks for a median ≤ 5 µs and a p99 ≤ 15 µs at 10 kHz. ``targets`` lists the targets with both paths'
values; ``met`` is the compiled path's.

The supervisor's watchdogs and limits are opened wide (and the sim's position range
widened) so that a stall or a controller excursion does not end the benchmark early:
this measures timing, not control. ``cc`` or ``cyclictest`` missing is reported, not fatal.

Usage::

    .venv/bin/python scripts/bench_loop.py --duration 10
    .venv/bin/python scripts/bench_loop.py --duration 3 --markdown   # also the README rows (stderr)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES

REPO = Path(__file__).resolve().parents[1]

_WIDE = ["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES]


def _percentiles_from_hist(hist: dict[int, int], overflows: int, total: int) -> dict[str, float | None]:
    """p50/p99/p99.9 (µs) from cyclictest's 1-µs histogram (overflows count as beyond the last bin)."""
    out: dict[str, float | None] = {}
    if total <= 0:
        return {"p50_us": None, "p99_us": None, "p999_us": None}
    for name, q in (("p50_us", 0.5), ("p99_us", 0.99), ("p999_us", 0.999)):
        need = q * total
        acc = 0
        val: float | None = None
        for us in sorted(hist):
            acc += hist[us]
            if acc >= need:
                val = float(us)
                break
        out[name] = val if val is not None else float("inf")  # in the overflow bucket
    out["overflows"] = float(overflows)
    return out


def run_cyclictest(interval_us: int, duration_s: float, cpu: int | None, hist_us: int = 1000) -> dict[str, Any]:
    """Run cyclictest once (SCHED_FIFO 80, one thread, mlockall) and parse its histogram."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return {"available": False,
                "reason": "cyclictest not found (Debian: apt-get install rt-tests)"}
    cmd = [exe, "-m", "-q", "-t", "1", "-p", "80", "-i", str(interval_us), "-D", f"{max(1, round(duration_s))}",
           "-h", str(hist_us)]
    if cpu is not None:
        cmd += ["-a", str(cpu)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return {"available": True, "ok": False, "reason": str(exc), "command": " ".join(cmd)}
    hist: dict[int, int] = {}
    info: dict[str, Any] = {"available": True, "ok": proc.returncode == 0, "command": " ".join(cmd)}
    total = overflows = 0
    for line in proc.stdout.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)$", line.strip())
        if m:
            hist[int(m.group(1))] = int(m.group(2))
            continue
        for key, name in (("Total", "total"), ("Min Latencies", "min_us"), ("Avg Latencies", "avg_us"),
                          ("Max Latencies", "max_us"), ("Histogram Overflows", "overflows")):
            m2 = re.match(rf"^# {key}:\s+(\d+)", line)
            if m2:
                info[name] = int(m2.group(1))
    total = int(info.get("total", sum(hist.values())))
    overflows = int(info.get("overflows", 0))
    info.update(_percentiles_from_hist(hist, overflows, total))
    info["late_by_a_period_fraction"] = _late_fraction(info, hist, interval_us)
    if proc.returncode != 0:
        info["stderr"] = proc.stderr.strip()[-500:]
    return info


BUSYWAIT_SRC = REPO / "scripts" / "busywait.c"


def build_busywait(out_dir: Path) -> tuple[Path | None, dict[str, Any]]:
    """Compile scripts/busywait.c with ``cc -O2``; (executable or None, how it went)."""
    cc = shutil.which(os.environ.get("CC", "cc"))
    if cc is None:
        return None, {"built": False, "reason": "no C compiler: `cc` not found (set CC or apt-get install gcc)"}
    exe = out_dir / "busywait"
    cmd = [cc, "-O2", "-o", str(exe), str(BUSYWAIT_SRC)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, {"built": False, "reason": f"{cc} failed: {exc}", "command": " ".join(cmd)}
    if proc.returncode != 0:
        return None, {"built": False, "reason": proc.stderr.strip()[-500:], "command": " ".join(cmd)}
    ver = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()
    return exe, {"built": True, "command": " ".join(cmd), "compiler": ver[0] if ver else cc}


#: the wait strategies (``loop.scheduler``)
STRATEGIES = ("other", "fifo")


def run_busywait(exe: Path | None, build: dict[str, Any], rate_hz: float, duration_s: float,
                 cpu: int | None, *, strategy: str = "other", work_ns: int = 0,
                 busy_wait_ns: int | None = None) -> dict[str, Any]:
    """One run of the C anchor with ``strategy`` (the loop's busy-wait default unless given); its JSON."""
    if exe is None:
        return {"available": False, **build}
    from puncture_rt.config.run import LoopSettings

    busy = LoopSettings().busy_wait_ns if busy_wait_ns is None else busy_wait_ns
    prio = LoopSettings().priority
    cmd = [str(exe), "--rate", str(rate_hz), "--duration", str(duration_s), "--policy", strategy,
           "--priority", str(prio), "--busy-wait-ns", str(busy), "--work-ns", str(max(0, int(work_ns)))]
    if cpu is not None:
        cmd += ["--cpu", str(cpu)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=duration_s + 60)
        out: dict[str, Any] = json.loads(proc.stdout)
    except (OSError, subprocess.TimeoutExpired, json.JSONDecodeError) as exc:
        return {"available": True, "ok": False, "reason": str(exc), "command": " ".join(cmd)}
    return {"available": True, "ok": proc.returncode == 0, "command": " ".join(cmd), **out}


def _late_fraction(ct: dict[str, Any], hist: dict[int, int], interval_us: int) -> float | None:
    """Fraction of cyclictest's cycles late by at least one period (overflows included)."""
    total = int(ct.get("total") or 0)
    if total <= 0:
        return None
    late = sum(n for us, n in hist.items() if us >= interval_us) + int(ct.get("overflows") or 0)
    return late / total


def run_loop(rate_hz: float, duration_s: float, controller: str | None, out_dir: Path, rt: bool,
             parts: bool = False, strategy: str = "fifo") -> dict[str, Any]:
    """One real-time run on the (widened) sim rig with recording; the timing part of its summary.

    ``tick_compute_us`` is the loop's own measurement (``service/realtime.py``'s part timer,
    ``parts.tick``): wall time from the tick's start to its return, every tick, as a
    0.5 µs-bin histogram (median and p99 to ±0.25 µs). The span is the driver's whole
    ``Run.tick``: the body's tick (read, checks, control, write, the sample's hand-off to
    the ring) and everything after it (counters, the mailbox poll every 64th tick, stop
    and start handling), for every tick of the run: the armed ticks and the stop ramp
    count as well as the running ones. Only the clock's own wait and lateness
    bookkeeping lie outside it. Without ``parts`` the loop times
    the whole tick alone (``timing="tick"``); with it, the read/control/write/hand-off
    stamps (about 10 clock reads and 4 histogram updates, interpreted) are inside the
    tick's figure too.
    """
    from puncture_rt.core.compile import jit
    from puncture_rt.config.controller import ControllerName
    from puncture_rt.config.loading import LoadedConfig, check_run_on_rig, load_rig, load_run
    from puncture_rt.config.rig import with_sensor_headroom
    from puncture_rt.service.realtime import run

    path = REPO / "configs" / "paper-cosine.toml"
    run_cfg = load_run(path, overrides=[*_WIDE, f"loop.scheduler={strategy}"])
    # the widened limits are checked against the widened sensors (resolve() would check the rig's own)
    rig = with_sensor_headroom(load_rig(run_cfg.rig_path(path), named_by=path))
    check_run_on_rig(run_cfg, rig, run_source=str(path))
    cfg = LoadedConfig(run=run_cfg, rig=rig, run_source=str(path), rig_source="sim rig with sensor headroom")
    name = ControllerName(controller or cfg.run.controller)
    out = out_dir / f"bench-{int(rate_hz)}.mcap"
    s = run(cfg, controller=name, duration_s=duration_s, rate_hz=rate_hz, out_path=out, rt=rt,
            timing=True if parts else "tick").to_dict()
    t = s["timing"]
    times = s.get("parts") or {}
    from bench_sim import compiled_kernels  # this script's directory is on sys.path

    return {
        "jit": jit.describe(), "compiled_kernels": compiled_kernels(), "controller": name.value,
        "rate_hz": s["rate_hz"], "duration_s": s["duration_s"], "final_state": s["final_state"],
        "fault": s["fault"], "stop_reason": s["stop_reason"],
        "lateness_us": {"p50": t.get("lateness_p50_us"), "p99": t.get("lateness_p99_us"),
                        "p999": t.get("lateness_p999_us"), "max": t.get("lateness_max_us"),
                        "mean": t.get("lateness_mean_us")},
        "ticks": t["ticks"], "missed_deadlines": t["missed_periods"], "late_ticks": t["late_ticks"],
        # the backend's background work in the slack (DaqBackend.idle: the sim's next noise block)
        "idle": {k: t.get(k) for k in ("idle_calls", "idle_total_ms", "idle_max_us", "idle_late_calls")},
        "missed_fraction": t["missed_periods"] / max(1, t["ticks"] + t["missed_periods"]),
        "tick_compute_us": times.get("tick"), "tick_compute_includes_part_stamps": parts,
        "parts_us": {k: v for k, v in times.items() if k != "tick"} if parts else None,
        "samples_recorded": (s.get("io") or {}).get("samples_written"), "ring_drops": s["ring"]["sample_drops"],
        "recording_complete": s.get("recording_complete"), "rt_setup": s["rt_setup"],
        "strategy": strategy, "busy_wait_ns": t.get("busy_wait_ns"),
        "max_consecutive_missed": t.get("max_consecutive_missed"),
    }


PATHS = ("compiled", "interpreted")

#: how the table names a strategy
STRATEGY_LABEL = {"other": "SCHED_OTHER busy-wait", "fifo": "SCHED_FIFO sleep + spin"}

#: issue 9's targets for ``run``
TICK_MEDIAN_TARGET_US = 5.0
TICK_P99_TARGET_US = 15.0
MISSED_RATIO_TARGET = 2.0


def run_loop_on(path: str, rate_hz: float, duration_s: float, controller: str | None, out_dir: Path,
                rt: bool, parts: bool, strategy: str = "fifo") -> dict[str, Any]:
    """:func:`run_loop` in a subprocess on ``path`` (``PUNCTURE_RT_JIT`` is read once per process)."""
    from bench_sim import run_on_path  # this script's directory is on sys.path

    args = ["--child-loop", str(rate_hz), "--duration", str(duration_s), "--out-dir", str(out_dir),
            "--strategy", strategy]
    args += (["--controller", controller] if controller else []) + (["--no-rt"] if not rt else [])
    args += ["--parts"] if parts else []
    return run_on_path(path, args, script=Path(__file__), timeout=duration_s + 300)


def _compare(ours: dict[str, Any], c: dict[str, Any]) -> dict[str, Any]:
    """Our missed fraction against the C loop's: ratio (or its lower bound) and the ≤ 2× target."""
    if not ours.get("ok"):
        return {"missed_ratio_ours_to_c": None, "missed_ratio_target": {"target": MISSED_RATIO_TARGET, "met": None}}
    r = _ratio(ours["missed_fraction"], c.get("missed_fraction"))
    out: dict[str, Any] = {"missed_ratio_ours_to_c": r}
    if c.get("missed_fraction") == 0 and c.get("deadlines"):
        # the C loop missed none: the ratio is at least ours ÷ (one missed period of its run)
        out["missed_ratio_lower_bound"] = ours["missed_fraction"] * float(c["deadlines"])
    out["missed_ratio_target"] = {"target": MISSED_RATIO_TARGET, "met": _met(r, ours["missed_fraction"], c)}
    return out


def targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    """issue 9's ``run`` targets with both paths' values; ``met`` is the compiled path's."""
    rows: list[dict[str, Any]] = []
    default = results.get("default_strategy", "fifo")
    by_rate = {e["rate_hz"]: e for e in results["runs"] if e.get("strategy", default) == default}
    ten = by_rate.get(10_000.0)
    if ten is not None:
        for key, stat, target in (("tick_compute_median", "median_us", TICK_MEDIAN_TARGET_US),
                                  ("tick_compute_p99", "p99_us", TICK_P99_TARGET_US)):
            vals = {p: ((ten["loop"].get(p) or {}).get("tick_compute_us") or {}).get(stat) for p in PATHS}
            after = vals["compiled"]
            rows.append({"key": key, "what": f"`run` at 10 kHz, tick compute {stat.split('_')[0]}",
                         "unit": "µs", "cmp": "<=", "target": target, **vals,
                         "met": None if after is None else after <= target})
    for e in sorted(results["runs"], key=lambda e: (e["rate_hz"], e.get("strategy", default) != default)):
        rate, strat = e["rate_hz"], e.get("strategy", default)
        vals = {p: e["compare"][p]["missed_ratio_ours_to_c"] if p in e["compare"] else None for p in PATHS}
        label = STRATEGY_LABEL.get(strat, strat) + (" (the default)" if strat == default else "")
        rows.append({"key": f"missed_ratio_{int(rate)}_{strat}", "unit": "× C loop", "cmp": "<=",
                     "strategy": strat,
                     "what": f"`run` at {rate / 1000:g} kHz, {label}: missed fraction ÷ the C loop's, same strategy",
                     "target": MISSED_RATIO_TARGET, **vals,
                     "met": (e["compare"].get("compiled") or {}).get("missed_ratio_target", {}).get("met"),
                     "c_missed_fraction": e["c_busywait"].get("missed_fraction"),
                     "missed_fraction": {p: (e["loop"].get(p) or {}).get("missed_fraction") for p in PATHS}})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="seconds per rate and path (default 30)")
    ap.add_argument("--rates", type=float, nargs="+", default=[10_000.0, 20_000.0, 50_000.0],
                    help="loop rates, Hz (default 10, 20 and 50 kHz)")
    ap.add_argument("--controller", default=None, help="controller (default: paper-cosine's, aretdic)")
    ap.add_argument("--paths", nargs="+", choices=PATHS, default=list(PATHS),
                    help="compiled and/or interpreted (PUNCTURE_RT_JIT=0), each in a subprocess (default both)")
    ap.add_argument("--no-rt", action="store_true", help="skip the real-time setup")
    ap.add_argument("--no-cyclictest", action="store_true", help="do not run cyclictest")
    ap.add_argument("--no-c", action="store_true", help="do not build and run the C busy-wait loop")
    ap.add_argument("--markdown", action="store_true", help="also print README table rows (on stderr)")
    ap.add_argument("--out-dir", type=Path, default=None, help="keep the recordings here (default: temp dir)")
    ap.add_argument("--parts", action="store_true",
                    help="also time read/control/write/hand-off (their stamps then count in the tick's time)")
    ap.add_argument("--strategies", nargs="+", choices=STRATEGIES, default=list(STRATEGIES),
                    help="wait strategies (loop.scheduler), each with its C anchor (default: both)")
    ap.add_argument("--strategy", choices=STRATEGIES, default="fifo", help=argparse.SUPPRESS)  # the child's
    ap.add_argument("--child-loop", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if not args.duration > 0 or any(not r > 0 for r in args.rates):
        print("bench_loop: --duration and --rates must be > 0", file=sys.stderr)
        return 2

    if args.child_loop is not None:  # one run on this process's path (see run_loop_on)
        with tempfile.TemporaryDirectory() as tmp:
            res = run_loop(args.child_loop, args.duration, args.controller, args.out_dir or Path(tmp),
                           rt=not args.no_rt, parts=args.parts, strategy=args.strategy)
        json.dump(res, sys.stdout, default=str)
        sys.stdout.write("\n")
        return 0

    cpu = max(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    results: dict[str, Any] = {"duration_s": args.duration, "controller": args.controller, "cpu": cpu,
                               "nproc": os.cpu_count(), "loadavg_1min": os.getloadavg()[0],
                               "rt_throttling": _rt_throttling(), "paths": args.paths,
                               "strategies": args.strategies, "default_strategy": _default_strategy(),
                               "command": "scripts/bench_loop.py " + " ".join(sys.argv[1:]), "runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = args.out_dir or Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        exe, build = (None, {"built": False, "reason": "--no-c"}) if args.no_c else build_busywait(Path(tmp))
        results["c_loop_build"] = build
        for rate in args.rates:
            for strat in args.strategies:
                results["runs"].append(_one_rate(rate, strat, args, exe, build, cpu, out_dir))
            if not args.no_cyclictest:
                ct = run_cyclictest(round(1e6 / rate), args.duration, cpu)
                for e in results["runs"]:
                    if e["rate_hz"] == rate:
                        e["cyclictest"] = ct
                        ct99 = ct.get("p99_us")
                        e["p99_ratio_ours_to_cyclictest"] = {
                            p: (o["lateness_us"]["p99"] / ct99) if o.get("ok") and o["lateness_us"]["p99"] is not None
                            and ct99 else None for p, o in e["loop"].items()}
    results["jit"] = next((o["jit"] for e in results["runs"] for p, o in e["loop"].items()
                           if p == "compiled" and o.get("ok")), None)
    results["targets"] = targets(results)
    results["failed"] = [f"run at {e['rate_hz'] / 1000:g} kHz, {p} path: {o.get('reason')}"
                         for e in results["runs"] for p, o in e["loop"].items() if not o.get("ok")]
    json.dump(results, sys.stdout, indent=2, default=str)
    sys.stdout.write("\n")
    if args.markdown:
        _markdown(results, args)
    for f in results["failed"]:
        print(f"bench_loop: {f}", file=sys.stderr)
    return 1 if results["failed"] else 0  # the JSON is complete either way; 1 says a part has no figure


def _one_rate(rate: float, strat: str, args: argparse.Namespace, exe: Path | None, build: dict[str, Any],
              cpu: int | None, out_dir: Path) -> dict[str, Any]:
    """Ours on each path, then the C anchor with the same strategy and our compiled tick's median as its work."""
    entry: dict[str, Any] = {"rate_hz": rate, "strategy": strat, "loop": {}, "compare": {}}
    for path in args.paths:
        print(f"bench_loop: {rate / 1000:g} kHz, {strat}, {path} path ...", file=sys.stderr, flush=True)
        entry["loop"][path] = run_loop_on(path, rate, args.duration, args.controller, out_dir, rt=not args.no_rt,
                                          parts=args.parts, strategy=strat)
    first = next((o for p in PATHS if (o := entry["loop"].get(p)) and o.get("ok")), None)
    median_us = ((first or {}).get("tick_compute_us") or {}).get("median_us")
    work_ns = round(1e3 * median_us) if median_us else 0
    print(f"bench_loop: {rate / 1000:g} kHz, {strat}, C anchor (work {work_ns} ns a tick) ...", file=sys.stderr,
          flush=True)
    c = run_busywait(exe, build, rate, args.duration, cpu, strategy=strat, work_ns=work_ns)
    entry["c_busywait"] = c
    for path, ours in entry["loop"].items():
        entry["compare"][path] = _compare(ours, c)
        if ours.get("ok") and c.get("ok"):  # the same strategy, checked: not assumed
            entry["compare"][path]["same_strategy"] = {
                "busy_wait_ns": (ours.get("busy_wait_ns"), c.get("busy_wait_ns")),
                "sched_fifo": (_fifo_granted(ours), bool(c.get("sched_fifo_ok"))),
                "cpu": (_pinned(ours), c.get("cpu"))}
    return entry


def _fifo_granted(ours: dict[str, Any]) -> bool:
    return any(r.get("step") == "sched_fifo" and r.get("ok") for r in ours.get("rt_setup") or [])


def _pinned(ours: dict[str, Any]) -> int | None:
    for r in ours.get("rt_setup") or []:
        m = re.match(r"pinned to CPU (\d+)", str(r.get("detail", ""))) if r.get("step") == "affinity" else None
        if m:
            return int(m.group(1))
    return None


def _default_strategy() -> str:
    from puncture_rt.config.run import LoopSettings

    return LoopSettings().scheduler.value


def _rt_throttling() -> dict[str, Any]:
    """The kernel's RT throttling: a SCHED_FIFO task that never sleeps (the C loop) gets at most
    runtime/period of each period and then waits, so it misses at least the rest."""
    out: dict[str, Any] = {}
    for name in ("sched_rt_runtime_us", "sched_rt_period_us"):
        try:
            out[name] = int(Path(f"/proc/sys/kernel/{name}").read_text())
        except (OSError, ValueError):
            out[name] = None
    rt, per = out["sched_rt_runtime_us"], out["sched_rt_period_us"]
    out["busy_loop_share_cap"] = rt / per if rt is not None and per and rt >= 0 else None
    return out


def _ratio(ours: float, c: float | None) -> float | None:
    """ours ÷ c, None when the C loop did not run or missed nothing (the ratio is then undefined)."""
    if c is None or not c > 0:
        return None
    return ours / c


def _met(ratio: float | None, ours: float, c: dict[str, Any]) -> bool | None:
    """The ≤ 2× target: None when there is no C figure; a C loop that missed nothing meets it only if we did too."""
    if c.get("missed_fraction") is None:
        return None
    if ratio is None:
        return ours == 0.0
    return ratio <= 2.0


def _markdown(results: dict[str, Any], args: argparse.Namespace) -> None:
    """README rows of the missed-fraction comparison (stderr); scripts/perf_table.py renders the full table."""
    cmd = f"`.venv/bin/python scripts/bench_loop.py --duration {args.duration:g} --markdown`"
    for e in results["runs"]:
        c = e["c_busywait"]
        c_txt = (f"C anchor {100 * c['missed_fraction']:.2f} %" if c.get("missed_fraction") is not None
                 else f"C loop not run ({c.get('reason')})")
        for path, ours in e["loop"].items():
            if not ours.get("ok"):
                print(f"| missed periods at {e['rate_hz'] / 1000:g} kHz, {path} | failed: {ours.get('reason')} "
                      f"| {cmd} |", file=sys.stderr)
                continue
            cmp_ = e["compare"][path]
            r = cmp_["missed_ratio_ours_to_c"]
            lb = cmp_.get("missed_ratio_lower_bound")
            ratio_txt = (f"ratio {r:.2f}" if r is not None else
                         f"ratio ≥ {lb:.0f} (the C loop missed none)" if lb else "ratio undefined")
            verdict = {True: "met", False: "**not met**", None: "not measured"}[cmp_["missed_ratio_target"]["met"]]
            print(f"| missed periods at {e['rate_hz'] / 1000:g} kHz, {path}, {e.get('strategy')}, ours vs the C "
                  "anchor (same strategy, same core), "
                  f"{args.duration:g} s each | ours {100 * ours['missed_fraction']:.2f} %, {c_txt}: {ratio_txt} "
                  f"(target ≤ 2×, {verdict}) | {cmd} |", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())

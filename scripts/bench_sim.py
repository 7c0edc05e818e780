#!/usr/bin/env python3
"""Lockstep speed, JIT start-up and sweep throughput, compiled and interpreted side by side.

Prints one JSON document. Every figure is measured in this invocation, once for the
compiled path and once for the interpreted one (``PUNCTURE_RT_JIT=0``), each in its own
subprocess (the path is chosen once per process), one after the other, so that the
ratios compare runs under the same load:

* ``lockstep``: the real-time factor (simulated s ÷ wall s, median of ``--repeat`` runs)
  of the whole ``simulate()`` call on the 6 s paper-cosine run (configs/paper-cosine.toml,
  its default rig, one core), with MCAP recording (zstd, in-process, as ``simulate --out``
  records) and without recording; the loop-only factor (``SimResult.wall_s``: set-up and
  the recorder's close left out) beside it. Each subprocess first runs a 10 ms simulate
  with and without recording, so the JIT's start-up is not in these figures.
* ``startup``: a subprocess that imports the package and runs a short simulate
  (``--startup-duration``, default 10 ms) twice; medians of ``--startup-repeat`` (2).
  *warm*: import time plus the extra cost of the first call over the second, with the
  kernels ready: ``warm_jit_s`` on numba's JIT with its cache populated
  (``PUNCTURE_RT_AOT=0``), ``warm_aot_s`` with the kernels compiled ahead of time
  (:mod:`puncture_rt.core.compile.aot`, no numba import; None when that module is not built for
  these sources). ``warm_s``, the target's figure, is the compiled path a user gets:
  the ahead-of-time one when built, else the JIT's (``warm_path`` says which). *cold*:
  the JIT subprocess with an empty, fresh ``NUMBA_CACHE_DIR``; its time from start to
  the first finished simulate minus the warm JIT one's, i.e. what compiling costs once
  (the ahead-of-time build's own compile time, recorded when it was built, is
  ``aot_build_compile_s``). Each run's ``import_parts_s`` splits its import; its
  ``bytecode`` says how many of the package's modules loaded a fresh ``.pyc`` (the rest
  were compiled from source, as under ``PYTHONDONTWRITEBYTECODE`` with no byte-compiled
  tree; the ahead-of-time build writes it). The interpreted path's import + first call
  is given for reference.
* ``floor`` (``--floor``): scripts/bench_floor.py's JSON, what the plant, the controller
  and the references cost alone in compiled code per tick, beside the whole tick: the
  floor under the lockstep and sweep targets (1000× real time leaves 100 ns a tick).
* ``throughput`` (``--throughput``): a batch of whole paper-cosine runs without
  recording on the sweep runner (:class:`puncture_rt.apps.sweep.runner.LocalRunner`,
  ``--workers``, default 2), in simulated s per wall s. ``cold_pool`` (1 run per worker)
  includes the worker processes' start (imports, JIT cache load); ``warm_pool`` is a
  later batch on the same pool (the target's figure), sized to take about ``--budget`` s
  (at most ``--runs`` runs) from the rate of a sizing batch of 1 run per worker on the
  already warm pool (a worker's first runs are slower, so the cold batch would size it
  far too small), so both paths take a bounded time although one is ~100× slower; a
  rate does not depend on the count. ``per_run_ms`` splits a warm run's worker time
  into the ``simulate()`` call and everything around it (task set-up, measurements,
  the outcome's trip back), as busy-worker ms per run.
  ``cpu_bound_estimate`` = workers × simulated s per busy worker s: what an idle machine
  would show.

``targets`` lists issue 9's targets with both paths' values and ``met`` (compiled path).
Numbers on this shared 2-core machine are pessimistic; ``loadavg_1min`` says how busy it was.

    .venv/bin/python scripts/bench_sim.py --repeat 3 --throughput

``--no-lockstep``, ``--no-startup``: skip those parts; ``--paths compiled``: one path only.
"""

from __future__ import annotations

import time

_T0 = time.perf_counter()  # the start-up stamp: before any puncture_rt (or numpy) import

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = str(REPO / "configs" / "paper-cosine.toml")
PATHS = ("compiled", "interpreted")

#: issue 9's targets: (key, what, unit, comparison, target)
TARGETS: tuple[tuple[str, str, str, str, float], ...] = (
    ("lockstep_recording", "lockstep speed, 6 s paper-cosine, MCAP zstd recording, 1 core", "× real time", ">=",
     200.0),
    ("lockstep_no_recording", "lockstep speed, 6 s paper-cosine, no recording, 1 core", "× real time", ">=",
     1000.0),
    ("jit_startup_warm", "compiled start-up, warm (import + first call; ahead-of-time kernels when built)", "s",
     "<=", 0.5),
    ("throughput", "sweep throughput, paper-cosine runs, no recording, 2 workers", "sim s / wall s", ">=",
     2000.0),
)


def _env(path: str, **extra: str) -> dict[str, str]:
    """The environment of a subprocess on ``path`` (compiled / interpreted)."""
    env = dict(os.environ)
    env["PUNCTURE_RT_JIT"] = "1" if path == "compiled" else "0"
    env.update(extra)
    return env


def run_on_path(path: str, args: list[str], *, script: Path | None = None, timeout: float | None = None,
                **extra_env: str) -> dict[str, Any]:
    """Run ``script`` (default: this one) in a subprocess on ``path`` with ``args``; its JSON or why it failed.

    The path is chosen once per process (``PUNCTURE_RT_JIT``), hence a subprocess per path.
    """
    cmd = [sys.executable, str((script or Path(__file__)).resolve()), *args]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(path, **extra_env), cwd=REPO,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"ok": False, "reason": f"no result within {timeout:g} s"}
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"ok": False, "reason": (proc.stderr.strip().splitlines() or ["no output"])[-1],
                "stderr_tail": proc.stderr.strip()[-2000:]}
    try:
        out: dict[str, Any] = json.loads(proc.stdout)
    except json.JSONDecodeError:
        return {"ok": False, "reason": "no JSON on stdout", "stdout_tail": proc.stdout[-1000:]}
    out["ok"] = True
    out["process_wall_s"] = wall
    return out


# ---------------------------------------------------------------- child side (one path)


def compiled_kernels() -> list[str]:
    """The package's ``@njit`` functions that ran compiled in this process (a compiled signature).

    ``jit.ENABLED`` only says numba is on; this says which kernels the measured code
    really ran compiled (empty: the hot path did not reach any kernel). On the
    ahead-of-time path no call is recorded: the kernels the package's modules hold
    as exported functions of that module are listed.
    """
    from puncture_rt.core.compile import jit

    if jit.describe()["aot"]:
        aot = {obj.__name__ for m, mod in list(sys.modules.items()) if m.startswith("puncture_rt") and mod is not None
               for obj in list(vars(mod).values())
               if type(obj).__name__ == "builtin_function_or_method" and obj.__name__.startswith("puncture_rt__")}
        return sorted(aot)
    try:
        from numba.core.registry import CPUDispatcher
    except ImportError:
        return []
    names = set()
    for mod_name, mod in list(sys.modules.items()):
        if not mod_name.startswith("puncture_rt") or mod is None:
            continue
        for attr, obj in list(vars(mod).items()):
            if isinstance(obj, CPUDispatcher) and obj.signatures:
                names.add(f"{obj.py_func.__module__}.{obj.py_func.__name__}")
    return sorted(names)


def _load(cfg_path: str) -> Any:
    from puncture_rt.config.loading import resolve

    return resolve(cfg_path)


def _parts(cfg: Any, controller: Any, n: int) -> dict[str, float]:
    """Mean µs per call of the rig's read+write and of the controller's step, each alone."""
    from puncture_rt.blocks.controllers import make_controller
    from puncture_rt.hal.base import Measurement
    from puncture_rt.hal.rig import make_rig

    rig = make_rig(cfg.rig, seed=0, period_ns=100_000)
    rig.open()
    m = Measurement()
    t0 = time.perf_counter_ns()
    for k in range(n):
        rig.read(k * 100_000, m)
        rig.write(1.0)
    rig_ns = (time.perf_counter_ns() - t0) / n
    ctl = make_controller(controller, cfg.run.gains, cfg.run.impedance)
    t0 = time.perf_counter_ns()
    for k in range(n):
        ctl.step(1.0 + 1e-3 * (k % 7), 2.0, 1.1, 0.0, 0.0, 3.0)
    ctl_ns = (time.perf_counter_ns() - t0) / n
    return {"rig_read_write_us": rig_ns / 1e3, "controller_step_us": ctl_ns / 1e3}


def child_lockstep(cfg_path: str, controller: str | None, repeat: int) -> dict[str, Any]:
    """Real-time factors of the scenario on this process's path (warmed up first)."""
    from puncture_rt.core.compile import jit
    from puncture_rt.config.controller import ControllerName
    from puncture_rt.run.clocks.lockstep import simulate

    cfg = _load(cfg_path)
    name = ControllerName(controller or cfg.run.controller)
    sim_s = cfg.run.scenario.duration_s
    runs: dict[str, list[float]] = {"recording": [], "no_recording": [], "recording_loop_only": [],
                                    "no_recording_loop_only": []}
    faults: set[str] = set()
    with tempfile.TemporaryDirectory() as tmp:
        simulate(cfg, controller=name, duration_s=0.01, out_path=Path(tmp) / "warm.mcap", keep_samples=False)
        simulate(cfg, controller=name, duration_s=0.01, keep_samples=False)
        for i in range(repeat):
            for key, out in (("recording", Path(tmp) / f"b{i}.mcap"), ("no_recording", None)):
                t0 = time.perf_counter()
                r = simulate(cfg, controller=name, out_path=out, keep_samples=False)
                wall = time.perf_counter() - t0
                if r.summary.fault is not None:
                    faults.add(r.summary.fault.check)
                runs[key].append(sim_s / wall)
                runs[key + "_loop_only"].append(sim_s / r.wall_s)
                if out is not None:
                    out.unlink()
    ticks = round(sim_s / cfg.run.gains.dt_s)
    med = {k: statistics.median(v) for k, v in runs.items()}
    return {"jit": jit.describe(), "compiled_kernels": compiled_kernels(), "controller": name.value,
            "simulated_s": sim_s, "ticks": ticks,
            "repeat": repeat, "faults": sorted(faults),
            "realtime_factor_median": med, "realtime_factor_all": runs,
            "us_per_tick_median": {k: 1e6 * sim_s / v / ticks for k, v in med.items()},
            "parts_us": _parts(cfg, name, 20_000)}


def child_startup(cfg_path: str, duration_s: float) -> dict[str, Any]:
    """Import + first short simulate, then the same simulate again (s, from this process's start)."""
    import numpy  # noqa: F401

    t_numpy = time.perf_counter()
    if os.environ.get("PUNCTURE_RT_JIT") != "0" and os.environ.get("PUNCTURE_RT_AOT") == "0":
        try:  # on the JIT path, numba's import on its own; the ahead-of-time path does not import it
            import numba  # noqa: F401
        except ImportError:
            pass
    t_numba = time.perf_counter()
    from puncture_rt.core.compile import jit

    t_jit = time.perf_counter()
    from puncture_rt.run.clocks.lockstep import simulate

    t_import = time.perf_counter()
    cfg = _load(cfg_path)
    t1 = time.perf_counter()
    simulate(cfg, duration_s=duration_s, keep_samples=False)
    t2 = time.perf_counter()
    simulate(cfg, duration_s=duration_s, keep_samples=False)
    t3 = time.perf_counter()
    first, second = t2 - t1, t3 - t2
    # after the start-up figures: what a call from Python costs on this path (µs, mean)
    calls = _parts(cfg, cfg.run.controller, 20_000)
    t4 = time.perf_counter()
    r = simulate(cfg, duration_s=0.2, keep_samples=False, block=False)
    calls["simulate_tick_by_tick_us_per_tick"] = 1e6 * (time.perf_counter() - t4) / max(1, r.summary.ticks)
    return {"jit": jit.describe(), "numba_cache_dir": os.environ.get("NUMBA_CACHE_DIR"), "calls_us": calls,
            "bytecode": _bytecode(), "import_s": t_import - _T0, "import_parts_s": {"numpy": t_numpy - _T0, "numba": t_numba - t_numpy,
                                                           "puncture_rt.core.compile.jit (JIT: its probe; AOT: key + load)":
                                                           t_jit - t_numba,
                                                           "the rest of puncture_rt": t_import - t_jit},
            "load_config_s": t1 - t_import, "first_simulate_s": first,
            "second_simulate_s": second, "start_to_first_done_s": t2 - _T0,
            "import_plus_first_call_s": (t_import - _T0) + (first - second)}


def _bytecode() -> dict[str, int]:
    """Of the package's modules this process imported, how many had a fresh ``.pyc`` to load.

    The others were compiled from source at import (an editable install under
    ``PYTHONDONTWRITEBYTECODE`` with no byte-compiled tree: ``python -m puncture_rt.core.compile.aot
    build`` writes it); the start-up figures depend on it, so the JSON says which it was.
    """
    mods = [m for name, m in list(sys.modules.items()) if name.startswith("puncture_rt") and m is not None
            and getattr(m, "__file__", "") and str(m.__file__).endswith(".py")]
    fresh = 0
    for m in mods:
        cached = getattr(m, "__cached__", None)
        try:
            fresh += bool(cached) and os.stat(cached).st_mtime >= os.stat(str(m.__file__)).st_mtime
        except OSError:
            pass
    return {"modules": len(mods), "from_fresh_pyc": fresh}


def child_throughput(cfg_path: str, controller: str | None, max_runs: int, workers: int,
                     budget_s: float) -> dict[str, Any]:
    """Simulated s per wall s of whole runs on the sweep runner: a cold pool, then the same pool warm.

    The cold batch is 1 run per worker (it includes the workers' start); then a sizing
    batch of 1 run per worker on the warm pool. The warm batch is sized from the sizing
    batch's runs (their own time, workers × simulated s per busy s) to take about
    ``budget_s`` (at least 1 run per worker, at most ``max_runs``), so that the same
    command measures the interpreted path (~1 s a run) and the compiled one (~ms a run)
    in a bounded time.
    """
    from puncture_rt.core.compile import jit
    from puncture_rt.apps.sweep.runner import LocalRunner, Outcome, Task

    cfg = _load(cfg_path)
    name = controller or cfg.run.controller
    run, rig = cfg.run.model_dump(mode="json"), cfg.rig.model_dump(mode="json")
    per_run = cfg.run.scenario.duration_s

    def batch(first_seed: int, n: int) -> list[Task]:
        return [Task(run=run, rig=rig, seed=first_seed + i, controller=name, rig_source=cfg.rig_source, key=i)
                for i in range(n)]

    def figures(res: list[Outcome], wall: float) -> dict[str, Any]:
        sim = sum(o.ran_s for o in res)
        busy = sum(o.wall_s for o in res)  # the simulate calls' own wall time, summed over workers
        return {"runs": len(res), "wall_s": wall, "simulated_s": sim, "sim_s_per_wall_s": sim / wall,
                "sim_s_per_worker_busy_s": sim / busy if busy > 0 else None,
                "faults": sorted({o.fault or o.error or "" for o in res} - {""})}

    load0 = os.getloadavg()[0]
    n_cold = workers
    with LocalRunner(workers) as pool:
        t0 = time.perf_counter()
        cold = figures(pool.map(batch(0, n_cold)), time.perf_counter() - t0)
        t0 = time.perf_counter()
        sizing = figures(pool.map(batch(n_cold, n_cold)), time.perf_counter() - t0)
        # from the runs' own time, not the wall (a worker's start would make a compiled batch far too small)
        est = workers * (sizing["sim_s_per_worker_busy_s"] or sizing["sim_s_per_wall_s"])
        n_warm = max(n_cold, min(max_runs, round(budget_s * est / per_run)))
        t0 = time.perf_counter()
        warm_res = pool.map(batch(2 * n_cold, n_warm))
        warm = figures(warm_res, time.perf_counter() - t0)
    busy = sum(o.wall_s for o in warm_res)
    worker_ms = 1e3 * warm["wall_s"] * workers / len(warm_res)
    return {"jit": jit.describe(), "controller": name, "workers": workers, "simulated_s_per_run": per_run,
            "recording": False, "budget_s": budget_s, "max_runs": max_runs, "cold_pool": cold,
            "sizing_batch": sizing, "warm_pool": warm,
            "per_run_ms": {"worker": worker_ms, "simulate": 1e3 * busy / len(warm_res),
                           "around_simulate": worker_ms - 1e3 * busy / len(warm_res)},
            "cpu_bound_estimate_sim_s_per_wall_s": (workers * warm["simulated_s"] / busy) if busy > 0 else None,
            "loadavg_1min_start_end": [load0, os.getloadavg()[0]], "nproc": os.cpu_count()}


# ---------------------------------------------------------------- parent side


def _side_by_side(name: str, paths: list[str], args: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for p in paths:
        print(f"bench_sim: {name}, {p} path ...", file=sys.stderr, flush=True)
        out[p] = run_on_path(p, args)
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def _get(d: dict[str, Any], *keys: str | int) -> Any:
    """``d[k1][k2]...`` or None when a level is missing (a failed or skipped part)."""
    cur: Any = d
    for k in keys:
        if isinstance(cur, dict) and k in cur:
            cur = cur[k]
        elif isinstance(cur, list) and isinstance(k, int) and k < len(cur):
            cur = cur[k]
        else:
            return None
    return cur


def _median_of(runs: list[dict[str, Any]], key: str) -> float | None:
    vals = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
    return statistics.median(vals) if vals else None


def _parts_median(runs: list[dict[str, Any]]) -> dict[str, float]:
    """Median of each import part over ``runs``, then the load-config and first-call extras."""
    keys = [k for r in runs[:1] for k in (r.get("import_parts_s") or {})]
    out = {k: statistics.median(r["import_parts_s"][k] for r in runs) for k in keys
           if all(k in (r.get("import_parts_s") or {}) for r in runs)}
    extra = [r["first_simulate_s"] - r["second_simulate_s"] for r in runs if "first_simulate_s" in r]
    if extra:
        out["first call minus second"] = statistics.median(extra)
    load = [r["load_config_s"] for r in runs if "load_config_s" in r]
    if load:  # beside the figure, not in it: the config's load and validation between import and first call
        out["load config (not in the figure)"] = statistics.median(load)
    return out


def _calls_median(runs: list[dict[str, Any]]) -> dict[str, float]:
    """Median over ``runs`` of each per-call cost (µs)."""
    ok = [r["calls_us"] for r in runs if r.get("ok") and "calls_us" in r]
    return {k: statistics.median(c[k] for c in ok) for k in (ok[0] if ok else {})}


def _aot_build_compile_s() -> float | None:
    """The ahead-of-time build's compile time as recorded beside the module it built (None: none built)."""
    for f in sorted((REPO / "src" / "puncture_rt").glob("_aot_kernels_*.json")):
        try:
            v = json.loads(f.read_text()).get("compile_s")
        except (OSError, json.JSONDecodeError):
            continue
        return float(v) if isinstance(v, (int, float)) else None
    return None


def startup_summary(cold: list[dict[str, Any]], warm: list[dict[str, Any]], interp: list[dict[str, Any]],
                    warm_aot: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The start-up figures (medians over the repeats) from the subprocesses (see the module docstring).

    ``warm`` are the JIT's warm runs, ``warm_aot`` the ahead-of-time ones (only those
    that really ran on the ahead-of-time kernels count).
    """
    aot_ok = [r for r in warm_aot or [] if r.get("ok") and _get(r, "jit", "aot")]
    cold_t, warm_t = _median_of(cold, "start_to_first_done_s"), _median_of(warm, "start_to_first_done_s")
    interp_t = _median_of(interp, "start_to_first_done_s")
    warm_jit = _median_of(warm, "import_plus_first_call_s")
    warm_aot_s = _median_of(aot_ok, "import_plus_first_call_s") if aot_ok else None
    why_not = None if aot_ok else next((_get(r, "jit", "aot_reason") for r in warm_aot or []
                                        if _get(r, "jit", "aot_reason")), "not measured")
    return {"repeat": len(warm),
            "cold_s": cold_t - warm_t if cold_t is not None and warm_t is not None else None,
            "warm_s": warm_aot_s if warm_aot_s is not None else warm_jit,
            "warm_path": "aot" if warm_aot_s is not None else "jit",
            "warm_jit_s": warm_jit, "warm_aot_s": warm_aot_s, "aot_not_used": why_not,
            "aot_build_compile_s": _aot_build_compile_s(),
            "warm_minus_interpreted_s": warm_t - interp_t if warm_t is not None and interp_t is not None else None,
            "interpreted_import_plus_first_call_s": _median_of(interp, "import_plus_first_call_s"),
            "calls_us_median": {k: _calls_median(v) for k, v in (("jit", warm), ("aot", aot_ok),
                                                                   ("interpreted", interp))},
            "parts_median_s": {"jit": _parts_median([r for r in warm if r.get("ok")]),
                               "aot": _parts_median(aot_ok),
                               "interpreted": _parts_median([r for r in interp if r.get("ok")])},
            "cold_runs": cold, "warm_runs": warm, "warm_aot_runs": warm_aot or [], "interpreted_runs": interp}


def targets(out: dict[str, Any]) -> list[dict[str, Any]]:
    """issue 9's targets with the value on each path and whether the compiled path meets it."""
    def value(key: str, path: str) -> float | None:
        if key == "lockstep_recording":
            return _get(out, "lockstep", path, "realtime_factor_median", "recording")
        if key == "lockstep_no_recording":
            return _get(out, "lockstep", path, "realtime_factor_median", "no_recording")
        if key == "jit_startup_warm":
            return _get(out, "startup", "warm_s") if path == "compiled" else None
        return _get(out, "throughput", path, "warm_pool", "sim_s_per_wall_s")

    rows = []
    for key, what, unit, cmp, target in TARGETS:
        vals = {p: value(key, p) for p in PATHS}
        after = vals["compiled"]
        met = None if after is None else (after >= target if cmp == ">=" else after <= target)
        compiled_really = _get(out, "jit", "compiled")
        rows.append({"key": key, "what": what, "unit": unit, "cmp": cmp, "target": target,
                     "interpreted": vals["interpreted"], "compiled": after, "met": met,
                     "compiled_path_active": compiled_really})
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print JSON."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--config", default=DEFAULT_CONFIG)
    ap.add_argument("--controller", default=None, help="controller (default: the config's)")
    ap.add_argument("--repeat", type=int, default=3, help="lockstep runs per path and mode (median; default 3)")
    ap.add_argument("--paths", nargs="+", choices=PATHS, default=list(PATHS))
    ap.add_argument("--no-lockstep", action="store_true", help="skip the lockstep part")
    ap.add_argument("--no-startup", action="store_true", help="skip the JIT start-up part")
    ap.add_argument("--startup-duration", type=float, default=0.01, help="the short simulate, s (default 0.01)")
    ap.add_argument("--startup-repeat", type=int, default=2,
                    help="start-up measurements per kind (median; default 2)")
    ap.add_argument("--throughput", action="store_true", help="also measure the sweep throughput")
    ap.add_argument("--runs", type=int, default=1000, help="most runs in the warm throughput batch (default 1000)")
    ap.add_argument("--budget", type=float, default=10.0,
                    help="wall time the warm throughput batch aims at, s (default 10; sizes the batch)")
    ap.add_argument("--workers", type=int, default=2, help="sweep workers (default 2)")
    ap.add_argument("--floor", action="store_true",
                    help="also measure the tick's pieces alone in compiled code (scripts/bench_floor.py)")
    ap.add_argument("--child", choices=("lockstep", "startup", "throughput"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.repeat < 1 or a.runs < 1 or a.workers < 1 or a.startup_repeat < 1 or not a.startup_duration > 0 or not a.budget > 0:
        print("bench_sim: --repeat, --runs, --workers and --startup-repeat must be >= 1, --startup-duration and --budget > 0",
              file=sys.stderr)
        return 2
    if not Path(a.config).is_file():
        print(f"bench_sim: {a.config}: no such config file", file=sys.stderr)
        return 2
    if a.child == "lockstep":
        res = child_lockstep(a.config, a.controller, a.repeat)
    elif a.child == "startup":
        res = child_startup(a.config, a.startup_duration)
    elif a.child == "throughput":
        res = child_throughput(a.config, a.controller, a.runs, a.workers, a.budget)
    else:
        res = parent(a)
    json.dump(res, sys.stdout, indent=2, default=str)
    sys.stdout.write("\n")
    failed = res.get("failed") or []
    for f in failed:
        print(f"bench_sim: {f}", file=sys.stderr)
    return 1 if failed else 0  # the JSON is complete either way; 1 says a part has no figure


def failures(out: dict[str, Any]) -> list[str]:
    """``"<part> <path>: <reason>"`` for every subprocess that did not deliver its JSON."""
    found: list[str] = []
    for part in ("lockstep", "throughput"):
        for p in PATHS:
            r = _get(out, part, p)
            if isinstance(r, dict) and r.get("ok") is False:
                found.append(f"{part}, {p} path: {r.get('reason')}")
    if _get(out, "floor", "ok") is False:
        found.append(f"floor: {_get(out, 'floor', 'reason')}")
    for kind in ("cold_runs", "warm_runs", "warm_aot_runs", "interpreted_runs"):
        for r in _get(out, "startup", kind) or []:
            if r.get("ok") is False:
                found.append(f"start-up, {kind[:-5]}: {r.get('reason')}")
    return found


def parent(a: argparse.Namespace) -> dict[str, Any]:
    """Every part on every path, each in subprocesses; the summary, ratios and targets."""
    common = ["--config", a.config] + (["--controller", a.controller] if a.controller else [])
    out: dict[str, Any] = {"config": a.config, "controller": a.controller, "nproc": os.cpu_count(),
                           "loadavg_1min_start": os.getloadavg()[0], "jit": None,
                           "command": "scripts/bench_sim.py " + " ".join(sys.argv[1:])}
    if not a.no_lockstep:
        ls = _side_by_side("lockstep", a.paths, ["--child", "lockstep", "--repeat", str(a.repeat), *common])
        ls["compiled_over_interpreted"] = {
            k: _ratio(_get(ls, "compiled", "realtime_factor_median", k),
                      _get(ls, "interpreted", "realtime_factor_median", k))
            for k in ("recording", "no_recording", "recording_loop_only", "no_recording_loop_only")}
        out["lockstep"] = ls
    if not a.no_startup and "compiled" in a.paths:
        st = ["--child", "startup", "--config", a.config, "--startup-duration", str(a.startup_duration)]
        cold, warm, warm_aot, interp = [], [], [], []
        for i in range(a.startup_repeat):
            print(f"bench_sim: start-up {i + 1}/{a.startup_repeat}: JIT cold cache, JIT warm cache, "
                  "ahead of time, interpreted ...", file=sys.stderr, flush=True)
            with tempfile.TemporaryDirectory(prefix="bench-numba-cache-") as cache:  # empty, fresh each time
                cold.append(run_on_path("compiled", st, NUMBA_CACHE_DIR=cache, PUNCTURE_RT_AOT="0"))
                # the cache the cold run filled
                warm.append(run_on_path("compiled", st, NUMBA_CACHE_DIR=cache, PUNCTURE_RT_AOT="0"))
            warm_aot.append(run_on_path("compiled", st, PUNCTURE_RT_AOT="1"))
            interp.append(run_on_path("interpreted", st))
        out["startup"] = startup_summary(cold, warm, interp, warm_aot)
    if a.throughput:
        tp: dict[str, Any] = {}
        for p in a.paths:
            print(f"bench_sim: throughput, {p} path ...", file=sys.stderr, flush=True)
            tp[p] = run_on_path(p, ["--child", "throughput", "--runs", str(a.runs), "--workers", str(a.workers),
                               "--budget", str(a.budget), *common])
        tp["compiled_over_interpreted"] = _ratio(_get(tp, "compiled", "warm_pool", "sim_s_per_wall_s"),
                                                 _get(tp, "interpreted", "warm_pool", "sim_s_per_wall_s"))
        out["throughput"] = tp
    if a.floor:
        print("bench_sim: the tick's pieces alone, compiled (scripts/bench_floor.py) ...", file=sys.stderr, flush=True)
        out["floor"] = run_on_path("compiled", ["--config", a.config], script=REPO / "scripts" / "bench_floor.py")
    out["loadavg_1min_end"] = os.getloadavg()[0]
    for where in (("lockstep", "compiled"), ("startup", "warm_runs", 0), ("throughput", "compiled")):
        out["jit"] = out["jit"] or _get(out, *where, "jit")  # what the "compiled" subprocesses really ran
    out["targets"] = targets(out)
    out["failed"] = failures(out)
    return out


if __name__ == "__main__":
    sys.exit(main())

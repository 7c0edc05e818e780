#!/usr/bin/env python3
"""Regenerate the README's performance table from the scripts that measure each row.

Row groups (``--rows``, comma-separated; default all of them):

* ``first_result``: ``git clone`` to the demo's table, median of 3 (scripts/first_result.py);
* ``reproduce``: the wall time of the whole ``reproduce`` (scripts/reproduce.py, the hour-long
  session study included; target ≤ 5 min);
* ``tune``: the robust tune's wall time, when ``puncture-rt tune`` has a ``--robust`` mode
  (else the row says "not measured");
* ``sim``: scripts/bench_sim.py (lockstep with and without recording, start-up, throughput);
* ``loop``: scripts/bench_loop.py (the 10 kHz tick, missed periods against the C anchor of
  the same wait strategy at 10, 20 and 50 kHz).

Each group's last measurement is kept in ``docs/perf-table.json`` (with its command, date
and the host's 1-min load average before and after), so ``--rows loop`` re-measures the
loop rows only and renders the others from their last measurement. The table is rewritten
between ``<!-- perf-table:begin -->`` and ``<!-- perf-table:end -->`` in README.md: one row
per target (what, before = interpreted, after = compiled, target, met?, the command that
measured it, the load while it was measured), rows of context without a target, and a line
saying when and on how many cores. No figure in it is typed by hand.

The default durations are modest so that the whole run takes a few minutes on this
2-core machine (more under load):

* bench_sim: ``--repeat 3`` lockstep runs per path and mode (6 s scenario each), the JIT
  start-up (3 short subprocesses), ``--throughput`` on 2 workers with a warm batch sized to
  take about 10 s per path, and ``--floor``: the tick's pieces alone in compiled code;
* bench_loop: ``--duration 20`` s per rate (10, 20, 50 kHz), strategy and path, plus the C
  loop and cyclictest for as long (about 8 minutes).

Usage::

    .venv/bin/python scripts/perf_table.py                 # measure every group, rewrite README.md
    .venv/bin/python scripts/perf_table.py --rows loop     # re-measure the loop rows only
    .venv/bin/python scripts/perf_table.py --json          # also print everything as JSON
    .venv/bin/python scripts/perf_table.py --no-write      # print the table, leave README.md
    .venv/bin/python scripts/perf_table.py --sim-json s.json --loop-json l.json   # render saved output

Exit code 2 with a one-line message when README.md lacks the markers, a saved JSON file
cannot be read, or a benchmark crashes; 1 when a part of a benchmark failed (the table
is written and names it: no figure is made up for it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
BEGIN = "<!-- perf-table:begin -->"
END = "<!-- perf-table:end -->"

SIM_ARGS = ["--repeat", "3", "--throughput", "--budget", "10", "--workers", "2", "--floor"]
# 20 s per rate, strategy and path: at 3 s a 10 kHz run misses a handful of periods, and a
# ratio of 5 to 1 (seen: "4.61x the C loop") judges the host's luck, not the loop
LOOP_ARGS = ["--duration", "20"]
FIRST_ARGS = ["--repeat", "3", "--cold-cache"]  # issue 23: every package from the registry
REPRODUCE_ARGS = ["--no-readme"]
#: issue 23 item 3: the robust tune in at most 10 min
TUNE_TARGET_S = 600.0
#: the robust tune that the row times once ``tune --robust`` exists (its smallest honest case)
TUNE_ARGS = ["tune", "configs/paper-cosine.toml", "--controller", "aretdic", "--budget", "100", "--json",
             "--accept-worse", "--force", "--out"]  # + a temporary patch file
GROUPS = ("first_result", "reproduce", "tune", "sim", "loop")
STORE = REPO / "docs" / "perf-table.json"
#: issue 23's targets for the rows that are not a bench's own
REPRODUCE_TARGET_S = 300.0


class TableError(Exception):
    """A one-line reason the table cannot be made (exit code 2)."""


# ---------------------------------------------------------------- rendering (pure: tested on canned JSON)


def fmt(v: float | None, unit: str = "") -> str:
    """A figure with 3 significant digits (no exponent below 1e6), or "—"."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    if math.isinf(v):
        return "∞"
    a = abs(v)
    if a >= 1e6:
        s = f"{v:.3g}"
    elif a >= 100:
        s = f"{v:.0f}"
    elif a >= 10:
        s = f"{v:.1f}"
    elif a >= 1:
        s = f"{v:.2f}"
    elif a == 0:
        s = "0"
    else:
        s = f"{v:.3g}"
    return f"{s} {unit}".strip() if unit else s


def _cmp_text(cmp: str, target: float, unit: str) -> str:
    return f"{'≥' if cmp == '>=' else '≤'} {fmt(target, unit)}"


def _met_text(met: bool | None) -> str:
    return {True: "met", False: "**not met**", None: "not measured"}[met]


def _get(d: Any, *keys: str | int) -> Any:
    cur = d
    for k in keys:
        if isinstance(cur, dict) and k in cur:
            cur = cur[k]
        elif isinstance(cur, list) and isinstance(k, int) and -len(cur) <= k < len(cur):
            cur = cur[k]
        else:
            return None
    return cur


def _bench_cmd(script: str, args: Sequence[str], src: dict[str, Any]) -> str:
    """The command that produced ``src``: as it recorded itself, else ``script args``."""
    cmd = src.get("command") or f"scripts/{script} {' '.join(args)}"
    return f"`.venv/bin/python {cmd.strip()}`"


def _load(*vals: Any) -> str:
    """The 1-min load average while a group was measured ("a–b"), or "not recorded"."""
    v = [float(x) for x in vals if isinstance(x, (int, float))]
    if not v:
        return "not recorded"
    return f"{min(v):.1f}" if round(min(v), 1) == round(max(v), 1) else f"{min(v):.1f}–{max(v):.1f}"


def _rec_load(rec: dict[str, Any] | None) -> str:
    return _load(*((rec or {}).get("load_1min") or []))


def extra_rows(store: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows of the groups that are not a bench's: first result, reproduce, the robust tune."""
    out: list[dict[str, Any]] = []
    fr = store.get("first_result")
    d = (fr or {}).get("data") or {}
    target = d.get("target_s", 45.0)
    cold = bool(d.get("cold_cache"))
    out.append({"what": "first result from `git clone` (venv, install, first simulation), median of 3"
                        + (", empty package caches" if cold else ", the machine's package caches"),
                "before": "—", "after": fmt(d.get("median_s"), "s") if d else "not measured",
                "target": _cmp_text("<=", target, "s"), "met": d.get("met") if d else None,
                "command": f"`python3 scripts/first_result.py --repeat 3{' --cold-cache' if cold else ''}`",
                "is_target": True,
                "load": _rec_load(fr)})
    rp = store.get("reproduce")
    d = (rp or {}).get("data") or {}
    wall = d.get("process_wall_s")
    runs = f", {d['runs']} runs, {fmt(d.get('cpu_s'), 's')} CPU" if d.get("runs") else ""
    out.append({"what": f"`reproduce` wall time (every table, figure and the hour-long sessions{runs})",
                "before": "—", "after": fmt(wall, "s") if wall is not None else "not measured",
                "target": _cmp_text("<=", REPRODUCE_TARGET_S, "s"),
                "met": None if wall is None else wall <= REPRODUCE_TARGET_S,
                "command": "`.venv/bin/python scripts/reproduce.py` (= `puncture-rt reproduce`)", "is_target": True,
                "load": _rec_load(rp)})
    tu = store.get("tune")
    d = (tu or {}).get("data") or {}
    wall = d.get("wall_s") if d.get("supported") else None
    after = (fmt(wall, "s") if wall is not None else "not measured" if not tu
             else "not measured: this `tune` has no robust tune" if not d.get("supported") else "failed")
    out.append({"what": "robust tune wall time (ARETDIC, budget 100: plant set × both trajectories × 20 s)",
                "before": "—", "after": after, "target": _cmp_text("<=", TUNE_TARGET_S, "s"),
                "met": None if wall is None else wall <= TUNE_TARGET_S,
                "command": f"`.venv/bin/puncture-rt {' '.join(TUNE_ARGS)} tuned.toml`", "is_target": True,
                "load": _rec_load(tu)})
    return out


def rows(sim: dict[str, Any], loop: dict[str, Any], sim_args: Sequence[str] = SIM_ARGS,
         loop_args: Sequence[str] = LOOP_ARGS, store: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """The table's rows, from the benchmarks' JSON (and ``store``'s other groups): targets first, then context.

    Each row: what, before (interpreted), after (compiled), target, met (bool or None; None
    for a context row or a figure that was not measured), command, load.
    """
    sim_cmd, loop_cmd = _bench_cmd("bench_sim.py", sim_args, sim), _bench_cmd("bench_loop.py", loop_args, loop)
    sim_load = _load(_get(sim, "loadavg_1min_start"), _get(sim, "loadavg_1min_end"))
    loop_load = _load(_get(loop, "loadavg_1min"), _get(loop, "loadavg_1min_end"))
    compiled_on = bool(_get(sim, "jit", "compiled")) or bool(_get(loop, "jit", "compiled"))
    out: list[dict[str, Any]] = extra_rows(store or {}) if store is not None else []
    for src, name, group in ((sim, "bench_sim.py", "sim"), (loop, "bench_loop.py", "loop")):
        if store is not None and not src:  # a group never measured: said, not left out
            out.append({"what": f"the rows of scripts/{name}", "before": "—", "after": "not measured",
                        "target": "—", "met": None, "command": f"`.venv/bin/python scripts/perf_table.py --rows {group}`",
                        "is_target": True, "load": "not recorded"})
    for src, cmd, ld in ((sim, sim_cmd, sim_load), (loop, loop_cmd, loop_load)):
        for t in src.get("targets") or []:
            unit = t["unit"]
            after = fmt(t.get("compiled"), unit) if compiled_on else "compiled path off"
            out.append({"what": t["what"], "before": fmt(t.get("interpreted"), unit), "after": after,
                        "target": _cmp_text(t["cmp"], t["target"], unit),
                        "met": t.get("met") if compiled_on else None, "command": cmd, "is_target": True,
                        "load": ld})
    # context: no target, but what a reader needs to read the targets
    st = sim.get("startup") or {}
    if st:
        cold = st.get("cold_s")
        cold_txt = fmt(cold, "s") + (" (noise: the cold runs were faster)" if cold is not None and cold < 0 else "")
        out.append({"what": "JIT start-up, cold cache (compiling once: first run minus warm run)",
                    "before": "—", "after": cold_txt, "target": "report", "met": None,
                    "command": sim_cmd, "is_target": False})
        out.append({"what": "start-up, import + first call (the warm figure's interpreted counterpart)",
                    "before": fmt(st.get("interpreted_import_plus_first_call_s"), "s"),
                    "after": fmt(st.get("warm_s"), "s"), "target": "—", "met": None, "command": sim_cmd,
                    "is_target": False})
        if st.get("warm_aot_s") is not None:
            out.append({"what": "start-up, import + first call, on numba's JIT (no ahead-of-time kernels)",
                        "before": "—", "after": fmt(st.get("warm_jit_s"), "s"), "target": "—", "met": None,
                        "command": sim_cmd, "is_target": False})
    fl = _get(sim, "floor", "ns_per_tick_median")
    if isinstance(fl, dict):
        budget = _get(sim, "floor", "budget_ns_for_1000x")
        sub = _get(sim, "floor", "plant_substeps_per_tick")
        why = f"— (1000× real time leaves {fmt(budget, 'ns')} a tick)" if budget is not None else "—"
        for key, label in (("plant", f"the simulated rig's mechanics ({sub} substeps)"),
                           ("controller", "the controller's step"), ("references", "the two references"),
                           ("tick", "the whole lockstep tick (no recording)")):
            if fl.get(key) is not None:
                out.append({"what": f"per tick, compiled, alone: {label}", "before": "—",
                            "after": fmt(fl[key], "ns"), "target": why, "met": None, "command": sim_cmd,
                            "is_target": False})
    for key, label in (("rig_read_write_us", "rig read + write"), ("controller_step_us", "controller step")):
        b, a = _get(sim, "lockstep", "interpreted", "parts_us", key), _get(sim, "lockstep", "compiled", "parts_us", key)
        if b is not None or a is not None:
            out.append({"what": f"one {label} called from Python, mean", "before": fmt(b, "µs"),
                        "after": fmt(a, "µs"), "target": "—", "met": None, "command": sim_cmd, "is_target": False})
    for e in loop.get("runs") or []:
        rate = f"{e['rate_hz'] / 1000:g} kHz" + (f", {e['strategy']}" if e.get("strategy") else "")
        mf = {p: _get(e, "loop", p, "missed_fraction") for p in ("interpreted", "compiled")}
        c_mf = _get(e, "c_busywait", "missed_fraction")
        out.append({"what": f"`run` at {rate}: periods missed (C anchor, same strategy: "
                            f"{fmt(100 * c_mf, '%') if c_mf is not None else 'not run'})",
                    "before": fmt(100 * mf["interpreted"], "%") if mf["interpreted"] is not None else "—",
                    "after": fmt(100 * mf["compiled"], "%") if mf["compiled"] is not None else "—",
                    "target": "—", "met": None, "command": loop_cmd, "is_target": False})
        p99 = {p: _get(e, "loop", p, "lateness_us", "p99") for p in ("interpreted", "compiled")}
        ct = _get(e, "cyclictest", "p99_us")
        out.append({"what": f"`run` at {rate}: lateness p99 (cyclictest p99: "
                            f"{fmt(ct, 'µs') if ct is not None else 'not run'})",
                    "before": fmt(p99["interpreted"], "µs"), "after": fmt(p99["compiled"], "µs"),
                    "target": "—", "met": None, "command": loop_cmd, "is_target": False})
    for r in out:
        r.setdefault("load", loop_load if r["command"] == loop_cmd else sim_load)
    return out


def _cell(s: str) -> str:
    return s.replace("|", "\\|").replace("\n", " ")


def render(sim: dict[str, Any], loop: dict[str, Any], sim_args: Sequence[str] = SIM_ARGS,
           loop_args: Sequence[str] = LOOP_ARGS, measured_at: str | None = None,
           store: dict[str, Any] | None = None) -> str:
    """The markdown block that goes between the markers (table + provenance line)."""
    lines = ["| what | before (interpreted) | after (compiled) | target | met? | command | 1-min load |",
             "|---|---|---|---|---|---|---|"]
    for r in rows(sim, loop, sim_args, loop_args, store):
        met = _met_text(r["met"]) if r["is_target"] else "—"
        lines.append("| " + " | ".join(_cell(x) for x in (r["what"], r["before"], r["after"], r["target"], met,
                                                            r["command"], r["load"])) + " |")
    jit = _get(sim, "jit") or _get(loop, "jit") or {}
    kernels = _get(sim, "lockstep", "compiled", "compiled_kernels")
    if kernels is None:
        kernels = _get(loop, "runs", 0, "loop", "compiled", "compiled_kernels")
    if jit.get("compiled") and kernels == []:
        path = (f"numba {jit.get('numba')} on, but **no kernel ran compiled** in the lockstep run: "
                f"the after column measures the interpreted hot path")
    elif jit.get("compiled"):
        n = f"; {len(kernels)} kernels ran compiled" if kernels is not None else ""
        how = (f"compiled ahead of time by numba {jit.get('numba')} ({jit.get('aot')})" if jit.get("aot")
               else f"compiled with numba {jit.get('numba')} (JIT)")
        path = f"{how}{n}"
    else:
        path = f"**the compiled path was off** ({jit.get('reason') or 'unknown'}): the after column is not measured"
    loads = [x for x in (_get(sim, "loadavg_1min_start"), _get(sim, "loadavg_1min_end"),
                         _get(loop, "loadavg_1min")) if x is not None]
    load = f"1-min load average {min(loads):.1f}–{max(loads):.1f}" if loads else "load not recorded"
    nproc = _get(sim, "nproc") or _get(loop, "nproc")
    when = f"{measured_at}, " if measured_at else ""
    failed = [*(sim.get("failed") or []), *(loop.get("failed") or [])]
    if failed:
        lines += ["", "**No figure, the benchmark failed:** " + "; ".join(_cell(f) for f in failed) + "."]
    dates = sorted({str(r.get("measured_at")) for r in (store or {}).values() if r.get("measured_at")})
    when = f"{when}groups measured {', '.join(dates)}; " if len(dates) > 1 else when
    lines += ["", f"Generated by `.venv/bin/python scripts/perf_table.py` ({when}{nproc} cores, {load}; "
              f"{path}). Before and after are measured in the same invocation, one after the other, "
              f"each path in its own process. \"met?\" judges the compiled path. A figure measured with a "
              f"1-min load above 1.5 on these 2 cores is not a quiet-host figure."]
    return "\n".join(lines)


def splice(readme: str, block: str, *, source: str = "README.md") -> str:
    """``readme`` with the text between the markers replaced by ``block``."""
    i, j = readme.find(BEGIN), readme.find(END)
    if i < 0 or j < 0 or j < i:
        raise TableError(f"{source}: no '{BEGIN}' ... '{END}' markers (add them where the table goes)")
    return readme[:i + len(BEGIN)] + "\n" + block + "\n" + readme[j:]


# ---------------------------------------------------------------- measuring


def _run_bench(script: str, args: Sequence[str]) -> dict[str, Any]:
    cmd = [sys.executable, str(REPO / "scripts" / script), *args]
    print(f"perf_table: {' '.join(cmd[1:])} ...", file=sys.stderr, flush=True)
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO)  # stderr: its progress, to ours
    if proc.returncode not in (0, 1):  # 1: JSON complete, but a part failed (its "failed" list; the table says it)
        raise TableError(f"scripts/{script} failed with exit code {proc.returncode}")
    try:
        out: dict[str, Any] = json.loads(proc.stdout)
    except json.JSONDecodeError as exc:
        raise TableError(f"scripts/{script} printed no JSON ({exc})") from None
    return out


def _read_json(path: Path) -> dict[str, Any]:
    try:
        out: dict[str, Any] = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise TableError(f"{path}: cannot read benchmark JSON ({exc})") from None
    return out


def _timed(cmd: list[str], timeout_s: float) -> tuple[subprocess.CompletedProcess[str], float]:
    print(f"perf_table: {' '.join(cmd)} ...", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, cwd=REPO, timeout=timeout_s)
    return proc, time.perf_counter() - t0


def _measure_reproduce() -> dict[str, Any]:
    """The whole ``reproduce`` (figures and report to a temporary folder, the README left alone), timed."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        proc, wall = _timed([sys.executable, str(REPO / "scripts" / "reproduce.py"), *REPRODUCE_ARGS,
                             "--docs", tmp], 7200.0)
    if proc.returncode != 0:
        raise TableError(f"scripts/reproduce.py failed with exit code {proc.returncode}")
    rep = json.loads(proc.stdout)
    return {"process_wall_s": wall, "runs_wall_s": rep.get("wall_s"), "runs": rep.get("runs"),
            "cpu_s": rep.get("cpu_s"), "workers": rep.get("workers"),
            "sessions_cpu_s": (rep.get("sessions") or {}).get("cpu_s")}


def _measure_tune() -> dict[str, Any]:
    """The robust tune (``tune``'s default since issue 19; ``--note4`` is the old one), timed."""
    import tempfile

    exe = Path(sys.executable).with_name("puncture-rt")
    helptext = subprocess.run([str(exe), "tune", "--help"], capture_output=True, text=True, cwd=REPO).stdout
    if "--note4" not in helptext:
        return {"supported": False}
    with tempfile.TemporaryDirectory() as tmp:
        proc, wall = _timed([str(exe), *TUNE_ARGS, str(Path(tmp) / "tuned.toml")], 7200.0)
    return {"supported": True, "ok": proc.returncode == 0, "wall_s": wall if proc.returncode == 0 else None}


def measure(group: str) -> dict[str, Any]:
    """One group's measurement, with the load before and after and the date."""
    l0 = os.getloadavg()[0]
    if group == "sim":
        data = _run_bench("bench_sim.py", SIM_ARGS)
    elif group == "loop":
        data = _run_bench("bench_loop.py", LOOP_ARGS)
    elif group == "first_result":
        proc, _ = _timed([sys.executable, str(REPO / "scripts" / "first_result.py"), *FIRST_ARGS], 7200.0)
        data = json.loads(proc.stdout)
    elif group == "reproduce":
        data = _measure_reproduce()
    else:
        data = _measure_tune()
    return {"data": data, "load_1min": [l0, os.getloadavg()[0]],
            "measured_at": time.strftime("%Y-%m-%d", time.gmtime())}


def _groups(text: str | None) -> tuple[str, ...]:
    if text is None:
        return GROUPS
    want = tuple(g.strip() for g in text.split(",") if g.strip())
    bad = [g for g in want if g not in GROUPS]
    if bad or not want:
        raise TableError(f"--rows {text!r}: one or more of {', '.join(GROUPS)}, comma-separated")
    return want


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--readme", type=Path, default=REPO / "README.md")
    ap.add_argument("--json", action="store_true", help="print the benchmarks' JSON and the rows on stdout")
    ap.add_argument("--no-write", action="store_true", help="print the table instead of rewriting the README")
    ap.add_argument("--rows", default=None, help=f"groups to measure, comma-separated: {', '.join(GROUPS)} "
                    "(default all; the others are rendered from --store)")
    ap.add_argument("--store", type=Path, default=STORE, help="each group's last measurement (JSON)")
    ap.add_argument("--sim-json", type=Path, help="render this saved bench_sim.py output instead of measuring")
    ap.add_argument("--loop-json", type=Path, help="render this saved bench_loop.py output instead of measuring")
    a = ap.parse_args(argv)
    try:
        if not a.no_write:  # refuse before minutes of measuring, not after
            if not a.readme.is_file():
                raise TableError(f"{a.readme}: no such file")
            splice(a.readme.read_text(encoding="utf-8"), "", source=str(a.readme))
        saved = a.sim_json is not None or a.loop_json is not None
        store: dict[str, Any] = _read_json(a.store) if a.store.is_file() else {}
        want = () if saved and a.rows is None else _groups(a.rows)
        for path, group in ((a.sim_json, "sim"), (a.loop_json, "loop")):
            if path is not None:
                data = _read_json(path)
                store[group] = {"data": data, "load_1min": None, "measured_at": None}
        for group in want:
            store[group] = measure(group)
            if not a.no_write and not saved:  # kept as soon as measured: a later failure loses nothing
                a.store.write_text(json.dumps(store, indent=1, default=str) + "\n", encoding="utf-8")
        sim = (store.get("sim") or {}).get("data") or {}
        loop = (store.get("loop") or {}).get("data") or {}
        block = render(sim, loop, measured_at=time.strftime("%Y-%m-%d", time.gmtime()), store=store)
        if a.no_write:
            if not a.json:
                print(block)
        else:
            text = a.readme.read_text(encoding="utf-8")
            a.readme.write_text(splice(text, block, source=str(a.readme)), encoding="utf-8")
            print(f"perf_table: {a.readme} updated", file=sys.stderr)
    except (TableError, subprocess.TimeoutExpired, json.JSONDecodeError) as exc:
        print(f"perf_table: {exc}", file=sys.stderr)
        return 2
    failed = [*(sim.get("failed") or []), *(loop.get("failed") or [])]
    if a.json:
        json.dump({"rows": rows(sim, loop, store=store), "bench_sim": sim, "bench_loop": loop, "markdown": block},
                  sys.stdout, indent=2, default=str)
        sys.stdout.write("\n")
    if failed:
        print(f"perf_table: {len(failed)} part(s) failed, the table says which", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

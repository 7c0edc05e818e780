#!/usr/bin/env python3
"""Robust-tune every law with the same budget; tuned against the paper's gains, tuning set and held-out set apart.

For each law, runs ``puncture-rt tune CONFIG --controller LAW --budget N --json`` (the
robust tune, docs/tuning.md) as a user would, writing ``OUT_DIR/LAW.toml`` (the patch,
unless the never-worse rule refused it) and ``OUT_DIR/LAW.json`` (its ``--json``). Prints
JSON: per law and set, the paper's and the tuned worst-case force RMSE and MAX (µN),
the worst chatter (V), the faults, the margin check, the RMSE reduction, the wall time
of the tune. With ``--docs``, the table between the ``<!-- robust-tune -->`` markers of
that file is rewritten from this run (never typed by hand).

    .venv/bin/python scripts/tuned_vs_paper.py --budget 100 --docs docs/tuning.md > robust.json

``--reuse`` takes a law's saved ``OUT_DIR/LAW.json`` instead of tuning it again (a
long campaign can be run a law at a time).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
LAWS = ("tdic", "artdic", "aretdic_i", "aretdic", "aretdic_nozdot")
MARK_BEGIN, MARK_END = "<!-- robust-tune -->", "<!-- /robust-tune -->"


def tune(law: str, a: argparse.Namespace, out_dir: Path) -> dict[str, Any]:
    """Run (or, with --reuse, read) one law's robust tune; its --json plus the exit code."""
    saved = out_dir / f"{law}.json"
    if a.reuse and saved.exists():
        return dict(json.loads(saved.read_text()))
    cmd = [sys.executable, "-c", "from puncture_rt.cli.main import app; app(prog_name='puncture-rt')",
           "tune", a.config, "--controller", law,
           "--budget", str(a.budget), "--out", str(out_dir / f"{law}.toml"), "--force", "--json"]
    cmd += ["--spec", a.spec] if a.spec else []
    cmd += ["--duration", str(a.window_s)] if a.window_s else []
    cmd += ["--workers", str(a.workers)] if a.workers else []
    cmd += ["--ray"] if a.ray else []
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env={**os.environ})
    if proc.returncode not in (0, 1) or not proc.stdout.strip():
        sys.stderr.write(proc.stderr[-3000:])
        raise SystemExit(f"tune {law} failed with exit code {proc.returncode}")
    d = dict(json.loads(proc.stdout))
    d["exit_code"] = proc.returncode
    if proc.returncode == 1:   # the never-worse rule refused the patch: no earlier patch may stand in for it
        (out_dir / f"{law}.toml").unlink(missing_ok=True)
    saved.write_text(json.dumps(d, indent=1) + "\n")
    return d


def _common_worst(paper: dict[str, Any], tuned: dict[str, Any]) -> tuple[float | None, float | None]:
    """Worst force RMSE over the runs both gains finished (like with like), µN: (paper, tuned)."""
    ok_p = {o["run"]: o["force_rmse_uN"] for o in paper["outcomes"] if o["fault"] is None and o["error"] is None}
    ok_t = {o["run"]: o["force_rmse_uN"] for o in tuned["outcomes"] if o["fault"] is None and o["error"] is None}
    both = sorted(set(ok_p) & set(ok_t))
    if not both:
        return None, None
    return max(ok_p[r] for r in both), max(ok_t[r] for r in both)


def summary(law: str, d: dict[str, Any]) -> dict[str, Any]:
    """One law's figures, per set."""
    out: dict[str, Any] = {"law": law, "candidates": d["candidates"], "wall_s": d.get("wall_s"),
                           "written": d.get("written"), "exit_code": d.get("exit_code", 0),
                           "chatter_cap_V": d["limits"]["chatter_cap_V"], "command": d.get("command")}
    for key in ("tuning", "held_out"):
        p, t = d[key]["paper"], d[key]["tuned"]
        cp, ct = _common_worst(p, t)
        red = None if p["force_rmse_q_uN"] is None or t["force_rmse_q_uN"] is None else \
            1.0 - t["force_rmse_q_uN"] / p["force_rmse_q_uN"]
        out[key] = {g: {"worst_rmse_uN": s["force_rmse_q_uN"], "worst_max_uN": s["force_max_q_uN"],
                        "chatter_max_V": s["chatter_max_V"], "faults": s["faults"], "runs": s["runs"],
                        "margin_ok": s["margin_ok"], "feasible": s["feasible"], "cost": s["cost"],
                        "k_hat_end_um_s2": s["k_hat_end_um_s2"]} for g, s in (("paper", p), ("tuned", t))}
        out[key]["rmse_reduction"] = red
        out[key]["common_worst_rmse_uN"] = {"paper": cp, "tuned": ct}
    return out


def stiff_rig(law: str, a: argparse.Namespace, out_dir: Path, window_s: float) -> dict[str, Any]:
    """The paper's and the tuned gains on hal/sim-stiff.toml (issue 19: "runs the stiff rig without a fault").

    Both trajectories, each stretched to ``window_s``, seed 0: worst force RMSE over the runs
    that finished (µN) and the faults.
    """
    import tomllib

    from puncture_rt.apps.sweep.runner import LocalRunner, Task
    from puncture_rt.config.loading import resolve

    patch_file = out_dir / f"{law}.toml"
    if not patch_file.exists():
        return {}
    with patch_file.open("rb") as fh:
        data = tomllib.load(fh)
    patch = {f"{t}.{k}": float(v) for t in ("gains", "impedance") for k, v in data.get(t, {}).items()}
    tasks = []
    for traj in ("paper-cosine", "paper-compound"):
        cfg = resolve(ROOT / "configs" / f"{traj}.toml", rig_path=ROOT / "hal" / "sim-stiff.toml")
        run, rig = cfg.run.model_dump(mode="json"), cfg.rig.model_dump(mode="json")
        total = sum(ph["duration_s"] for ph in run["scenario"]["phases"])
        run["scenario"]["phases"][-1]["duration_s"] += max(0.0, window_s - total)
        tasks += [Task(run=run, rig=rig, patch=p, controller=law, rig_source=traj, key=k)
                  for k, p in enumerate(({}, patch))]
    with LocalRunner(a.workers or 1) as pool:
        outs = pool.map(tasks)
    res: dict[str, Any] = {}
    for k, g in enumerate(("paper", "tuned")):
        mine = [o for o in outs if o.key == k]
        ok = [o.force_rmse_uN for o in mine if o.ok]
        res[g] = {"worst_rmse_uN": max(ok) if ok else None, "faults": sum(1 for o in mine if not o.ok),
                  "runs": len(mine)}
    return res


def _f(v: float | None, fmt: str = ".3g") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _k(lo_hi: list[float | None]) -> str:
    lo, hi = lo_hi
    return "–" if lo is None or hi is None else (f"{lo:.3g}" if lo == hi else f"{lo:.3g}–{hi:.3g}")


def markdown(rows: list[dict[str, Any]], command: str) -> str:
    """The results table: paper against tuned, held-out set first."""
    lines = [f"Measured with `{command}`. Worst case over plant × trajectory; force in µN, chatter (rms of u "
             "above 500 Hz) in V; faults are runs stopped by the supervisor out of all runs of the set; the "
             "worst RMSE and MAX are over the runs that finished, \"both finished\" over the runs both gains "
             "finished.", "",
             "| law | set | paper: worst f RMSE | tuned: worst f RMSE | reduction | both finished: paper / tuned "
             "| paper: worst f MAX | tuned: worst f MAX | paper: chatter | tuned: chatter | faults paper / tuned "
             "| tuned: k̂ at end, µm/s² | margin (M̃×1.5) tuned | tuned feasible | candidates, wall |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    stiff = ["", "The stiff rig (`hal/sim-stiff.toml`, 160 Hz; both trajectories, 20 s, seed 0), outside both "
             "plant sets' draws but at the end of their resonance range:", "",
             "| law | paper: worst f RMSE, µN | paper: faults | tuned: worst f RMSE, µN | tuned: faults |",
             "|---|---|---|---|---|"]
    for r in rows:
        st = r.get("stiff_rig") or {}
        if st:
            stiff.append(f"| {r['law']} | {_f(st['paper']['worst_rmse_uN'])} | {st['paper']['faults']}/"
                         f"{st['paper']['runs']} | {_f(st['tuned']['worst_rmse_uN'])} | {st['tuned']['faults']}/"
                         f"{st['tuned']['runs']} |")
        else:
            stiff.append(f"| {r['law']} | – | – | no patch written | – |")
    for r in rows:
        for key, label in (("held_out", "held-out"), ("tuning", "tuning")):
            s = r[key]
            p, t, c = s["paper"], s["tuned"], s["common_worst_rmse_uN"]
            red = "–" if s["rmse_reduction"] is None else f"{100 * s['rmse_reduction']:.0f} %"
            margin = {True: "ok", False: "fault", None: "n/a"}[t["margin_ok"]]
            lines.append(f"| {r['law']} | {label} | {_f(p['worst_rmse_uN'])} | {_f(t['worst_rmse_uN'])} | {red} | "
                         f"{_f(c['paper'])} / {_f(c['tuned'])} | {_f(p['worst_max_uN'])} | {_f(t['worst_max_uN'])} | "
                         f"{_f(p['chatter_max_V'])} | {_f(t['chatter_max_V'])} | {p['faults']}/{p['runs']} / "
                         f"{t['faults']}/{t['runs']} | {_k(t['k_hat_end_um_s2'])} | {margin} | {'yes' if t['feasible'] else 'no'} | "
                         f"{r['candidates']}, {_f(r['wall_s'], '.0f')} s |")
    return "\n".join(lines + stiff)


def rewrite_docs(path: Path, table: str) -> None:
    """Replace the text between the markers of ``path`` with ``table``."""
    text = path.read_text()
    i, j = text.index(MARK_BEGIN), text.index(MARK_END)
    path.write_text(text[:i + len(MARK_BEGIN)] + "\n\n" + table + "\n\n" + text[j:])


def main() -> int:
    """Tune each law, print the summary JSON, optionally rewrite the docs' table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper-cosine.toml", help="run file with the paper's gains")
    ap.add_argument("--laws", default=",".join(LAWS))
    ap.add_argument("--budget", type=int, default=100, help="candidates per law (the same for every law)")
    ap.add_argument("--spec", default=None, help="the robust tune's spec (default: its built-in defaults)")
    ap.add_argument("--window-s", type=float, default=None, help="seconds per run (default: the spec's window_s)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--ray", action="store_true")
    ap.add_argument("--out-dir", default="configs/tuned", help="where the patches and each law's JSON go")
    ap.add_argument("--reuse", action="store_true", help="take a law's saved OUT_DIR/LAW.json instead of tuning")
    ap.add_argument("--docs", default=None, help="markdown file whose marked table to rewrite")
    a = ap.parse_args()
    out_dir = Path(a.out_dir) if Path(a.out_dir).is_absolute() else ROOT / a.out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for law in a.laws.split(","):
        row = summary(law, tune(law, a, out_dir))
        row["stiff_rig"] = stiff_rig(law, a, out_dir, a.window_s or 20.0)
        rows.append(row)
    command = "python scripts/tuned_vs_paper.py " + " ".join(sys.argv[1:])
    print(json.dumps({"command": command, "laws": rows}, indent=1))
    if a.docs:
        rewrite_docs(Path(a.docs), markdown(rows, command))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

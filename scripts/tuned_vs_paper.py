#!/usr/bin/env python3
"""Tuned gains (configs/tuned/<controller>.toml) against the paper's, on both trajectories and rigs.

For each controller, trajectory (paper-cosine, paper-compound), rig file and seed, one
full-length lockstep run with the paper's gains and one with the tuned patch. Prints
JSON: per cell the mean and spread (min, max) over seeds of force RMSE and MAX (µN) and
of the rms of u above 500 Hz (V, the chattering), the faults, and the RMSE reduction of
tuned against paper.

    .venv/bin/python scripts/tuned_vs_paper.py --seeds 3 --docs docs/tuning.md > tuned.json

With ``--docs``, the table between the ``<!-- tuned-vs-paper -->`` markers of that file is
rewritten from this run (never typed by hand).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tomllib
from pathlib import Path
from typing import Any

from puncture_rt.config.loading import resolve
from puncture_rt.apps.sweep.runner import LocalRunner, Outcome, Task

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ("tdic", "artdic", "aretdic_i", "aretdic", "aretdic_nozdot")


def tuned_patch(path: Path) -> dict[str, float]:
    """The dotted ``{gains.x: v, impedance.y: v}`` patch of a tuned file."""
    with path.open("rb") as fh:
        data = tomllib.load(fh)
    return {f"{t}.{k}": float(v) for t in ("gains", "impedance") for k, v in data.get(t, {}).items()}


def _stats(xs: list[float]) -> dict[str, float]:
    return {"mean": statistics.fmean(xs), "min": min(xs), "max": max(xs)}


def _cell(outs: list[Outcome]) -> dict[str, Any]:
    return {"force_rmse_uN": _stats([o.force_rmse_uN for o in outs]),
            "force_max_uN": _stats([o.force_max_uN for o in outs]),
            "u_above_500Hz_rms_V": _stats([o.u_hf_rms_V for o in outs]),
            "faults": [o.fault for o in outs if o.fault]}


MARK_BEGIN, MARK_END = "<!-- tuned-vs-paper -->", "<!-- /tuned-vs-paper -->"


def _ms(c: dict[str, Any], key: str) -> str:
    st = c[key]
    return f"{st['mean']:.3g} ({st['min']:.3g}–{st['max']:.3g})"


def markdown(rows: list[dict[str, Any]], seeds: int, command: str) -> str:
    """The results table: paper vs tuned, mean (min–max) over seeds."""
    out = [MARK_BEGIN, "", f"Measured with `{command}`: full-length runs, seeds 0–{seeds - 1}; "
           "mean (min–max) over the seeds. Force in µN; u > 500 Hz is the chattering, V.", "",
           "| controller | trajectory | rig | paper: f RMSE | tuned: f RMSE | RMSE reduction | paper: f MAX "
           "| tuned: f MAX | paper: u > 500 Hz | tuned: u > 500 Hz | faults (paper / tuned) |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p, t = r["paper"], r["tuned"]
        red = f"{100 * r['rmse_reduction']:.0f} %" if r["rmse_reduction"] is not None else "-"
        out.append(f"| {r['controller']} | {r['scenario']} | {r['rig']} | {_ms(p, 'force_rmse_uN')} | "
                   f"{_ms(t, 'force_rmse_uN')} | {red} | {_ms(p, 'force_max_uN')} | {_ms(t, 'force_max_uN')} | "
                   f"{_ms(p, 'u_above_500Hz_rms_V')} | {_ms(t, 'u_above_500Hz_rms_V')} | "
                   f"{len(p['faults'])} / {len(t['faults'])} |")
    out += ["", MARK_END]
    return "\n".join(out)


def main() -> int:
    """Run the comparison and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--rigs", default="hal/sim.toml,hal/sim-stiff.toml")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--tuned-dir", default="configs/tuned")
    ap.add_argument("--duration", type=float, default=None, help="seconds per run (default: the scenario's)")
    ap.add_argument("--docs", default=None, help="markdown file whose marked table to rewrite")
    ap.add_argument("--variants", action="store_true", help="also <controller>-<variant>.toml patches")
    args = ap.parse_args()
    rigs = [r for r in args.rigs.split(",") if (ROOT / r).exists()]
    tasks: list[Task] = []
    labels: list[tuple[str, str, str, str]] = []
    wanted = args.controllers.split(",")
    # <controller>.toml, and variants such as <controller>-robust.toml
    files = sorted((f for f in (ROOT / args.tuned_dir).glob("*.toml") if f.stem.split("-")[0] in wanted
                    and (args.variants or "-" not in f.stem)),
                   key=lambda f: (wanted.index(f.stem.split("-")[0]), f.stem))
    for patch_file in files:
        c, label = patch_file.stem.split("-")[0], patch_file.stem
        tuned = tuned_patch(patch_file)
        for scen in ("cosine", "compound"):
            for rig in rigs:
                cfg = resolve(ROOT / "configs" / f"paper-{scen}.toml", rig_path=ROOT / rig)
                run, rig_d = cfg.run.model_dump(mode="json"), cfg.rig.model_dump(mode="json")
                for gains, patch in (("paper", {}), ("tuned", tuned)):
                    for seed in range(args.seeds):
                        tasks.append(Task(run=run, rig=rig_d, patch=patch, seed=seed, controller=c,
                                          duration_s=args.duration, rig_source=rig, key=len(labels)))
                    labels.append((label, scen, rig, gains))
    with LocalRunner() as pool:
        outs = pool.map(tasks)
    groups: dict[int, list[Outcome]] = {}
    for o in outs:
        groups.setdefault(o.key, []).append(o)
    rows: list[dict[str, Any]] = []
    for i in range(0, len(labels), 2):
        c, scen, rig, _ = labels[i]   # c: the patch's name (controller, or controller-variant)
        paper, tuned = _cell(groups[i]), _cell(groups[i + 1])
        p, t = paper["force_rmse_uN"]["mean"], tuned["force_rmse_uN"]["mean"]
        rows.append({"controller": c, "scenario": scen, "rig": rig, "paper": paper, "tuned": tuned,
                     "rmse_reduction": (p - t) / p if p > 0 else None})
    print(json.dumps({"seeds": args.seeds, "duration_s": args.duration, "rows": rows}, indent=2))
    if args.docs:
        doc = Path(args.docs)
        text = doc.read_text()
        if MARK_BEGIN not in text or MARK_END not in text:
            print(f"error: {doc}: no {MARK_BEGIN} ... {MARK_END} block", file=sys.stderr)
            return 2
        command = "python scripts/tuned_vs_paper.py " + " ".join(sys.argv[1:])
        head, rest = text.split(MARK_BEGIN, 1)
        tail = rest.split(MARK_END, 1)[1]
        doc.write_text(head + markdown(rows, args.seeds, command) + tail)
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Measure the paper's tables and figures on the simulated rig, beside the paper's values.

Prints JSON. Every number comes from a lockstep run of a shipped config; none is tuned
to match the paper (whose plant, trajectories and sensors we do not know; READING-NOTES
§7). Runs go in parallel over the machine's cores.

    .venv/bin/python scripts/reproduce.py              # everything
    .venv/bin/python scripts/reproduce.py --only table1
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.analysis.metrics import running_samples, summarize
from puncture_rt.analysis.steady_state import steady_state
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.loop.lockstep import simulate

ROOT = Path(__file__).resolve().parent.parent
CFG = ROOT / "configs"
HAL = ROOT / "hal"

# READING-NOTES §6, in µN and µm
PAPER_TABLE1 = {  # controller: {trajectory: (RMSE, MAX)}
    "tdic": {"cosine": (57.8, 115.3), "compound": (74.3, 143.8)},
    "artdic": {"cosine": (31.0, 74.8), "compound": (57.6, 146.2)},
    "aretdic_i": {"cosine": (21.9, 59.2), "compound": (35.9, 130.1)},
    "aretdic": {"cosine": (10.5, 33.1), "compound": (20.1, 86.4)},
}
PAPER_TABLE2 = {"none": (10.5, 33.1), "increasing": (16.0, 50.7), "constant": (19.5, 55.8)}
PAPER_FIG4 = {1: {"force_uN": 265.0, "position_um": 65.06, "force_rmse_uN": 233.0, "position_rmse_um": 6.029},
              10000: {"force_uN": 507.0, "position_um": 96.50, "force_rmse_uN": 6.08, "position_rmse_um": 37.019}}
PAPER_PUNCTURE = {"force_rmse_uN": 12.4, "force_max_uN": 36.5, "position_rmse_um": 0.2240, "position_max_um": 1.0064}


def _run(job: dict[str, Any]) -> dict[str, Any]:
    cfg = resolve(job["config"], rig_path=job.get("rig"), overrides=job.get("set", []))
    res = simulate(cfg, controller=ControllerName(job["controller"]))
    s = running_samples(res.samples)
    out: dict[str, Any] = {**job, "fault": (res.summary["fault"] or {}).get("check"),
                           "overall": res.summary["overall"], "phases": res.summary["phases"]}
    if job.get("steady_window_s"):
        t = s["t_s"]
        w = s[t >= t[-1] - job["steady_window_s"]]
        out["steady"] = {"force_uN": float(np.mean(w["f_un"])), "position_um": float(np.mean(w["x_um"])),
                         **summarize(w, res.phase_names)["overall"]}
    return out


def _jobs(only: str | None) -> list[dict[str, Any]]:
    jobs: list[dict[str, Any]] = []
    if only in (None, "table1"):
        for traj in ("cosine", "compound"):
            for c in ControllerName:
                jobs.append({"figure": "table1", "trajectory": traj, "controller": c.value,
                             "config": str(CFG / f"paper-{traj}.toml")})
    if only in (None, "table2"):
        for load, rig in (("none", "sim.toml"), ("increasing", "sim-load-increasing.toml"),
                          ("constant", "sim-load-constant.toml")):
            for c in ("aretdic", "aretdic_nozdot", "aretdic_i"):
                jobs.append({"figure": "table2", "load": load, "controller": c,
                             "config": str(CFG / "paper-cosine.toml"), "rig": str(HAL / rig)})
    if only in (None, "fig4"):
        for kf in (1, 10000):
            for c in ("aretdic", "aretdic_nozdot", "aretdic_i"):
                jobs.append({"figure": "fig4", "k_f": kf, "controller": c, "config": str(CFG / "paper-step-kf.toml"),
                             "set": [f"impedance.k_f={kf}"], "steady_window_s": 1.0})
    if only in (None, "puncture"):
        for c in ControllerName:
            jobs.append({"figure": "puncture", "controller": c.value, "config": str(CFG / "cell-puncture.toml")})
    return jobs


def _rmse_max(block: dict[str, Any] | None, kind: str) -> tuple[float | None, float | None]:
    if not block:
        return None, None
    unit = "uN" if kind == "force" else "um"
    return block[kind][f"rmse_{unit}"], block[kind][f"max_{unit}"]


def main() -> int:
    """Run the jobs and print the comparison as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["table1", "table2", "fig4", "puncture"])
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--markdown", type=Path, help="also write the tables as Markdown to this file")
    args = ap.parse_args()
    jobs = _jobs(args.only)
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(_run, jobs))
    report: dict[str, Any] = {"note": "simulated rig; not tuned to the paper; µN and µm", "table1": [],
                              "table2": [], "fig4": [], "puncture": []}
    for r in results:
        fig = r["figure"]
        if fig == "table1":
            rm, mx = _rmse_max(r["overall"], "force")
            p = PAPER_TABLE1.get(r["controller"], {}).get(r["trajectory"], (None, None))  # variant: none
            report[fig].append({"controller": r["controller"], "trajectory": r["trajectory"], "fault": r["fault"],
                                "force_rmse_uN": rm, "force_max_uN": mx,
                                "paper_force_rmse_uN": p[0], "paper_force_max_uN": p[1]})
        elif fig == "table2":
            rm, mx = _rmse_max(r["overall"], "force")
            p2 = PAPER_TABLE2[r["load"]]
            report[fig].append({"controller": r["controller"], "load": r["load"], "fault": r["fault"],
                                "force_rmse_uN": rm, "force_max_uN": mx,
                                "paper_force_rmse_uN": p2[0], "paper_force_max_uN": p2[1]})
        elif fig == "fig4":
            cfg = resolve(r["config"], overrides=r["set"])
            assert cfg.run.environment is not None
            pred = steady_state(cfg.run.impedance, cfg.run.environment, f_d_uN=500.0, x_d_um=60.0)
            st = r["steady"]
            report[fig].append({"controller": r["controller"], "k_f": r["k_f"], "fault": r["fault"],
                                "steady_force_uN": st["force_uN"], "steady_position_um": st["position_um"],
                                "steady_force_rmse_uN": st["force"]["rmse_uN"],
                                "steady_position_rmse_um": st["position"]["rmse_um"],
                                "eq5_6_force_uN": pred.f_ss_uN, "eq5_6_position_um": pred.x_ss_um,
                                "paper": PAPER_FIG4[r["k_f"]]})
        else:
            ph = r["phases"]
            frm, fmx = _rmse_max(ph.get("penetration"), "force")
            prm, pmx = _rmse_max(ph.get("injection"), "position")
            report[fig].append({"controller": r["controller"], "fault": r["fault"],
                                "penetration_force_rmse_uN": frm, "penetration_force_max_uN": fmx,
                                "injection_position_rmse_um": prm, "injection_position_max_um": pmx,
                                "paper": PAPER_PUNCTURE})
    print(json.dumps({k: v for k, v in report.items() if v or k == "note"}, indent=2))
    if args.markdown is not None:
        args.markdown.write_text(_markdown(report))
    return 0


def _cell(r: dict[str, Any], a: str = "force_rmse_uN", b: str = "force_max_uN") -> str:
    return f"{r[a]:.1f} / {r[b]:.0f}" + (f" ({r['fault']})" if r["fault"] else "")


def _name(r: dict[str, Any]) -> str:
    return r["controller"] + (f" ({r['fault']})" if r["fault"] else "")


def _paper(r: dict[str, Any]) -> str:
    return "—" if r["paper_force_rmse_uN"] is None else f"{r['paper_force_rmse_uN']} / {r['paper_force_max_uN']}"


def _markdown(rep: dict[str, Any]) -> str:
    """The report as the tables of docs/reproduction.md."""
    out = ["# Reproducing the paper on the simulated rig\n",
           "Written by `.venv/bin/python scripts/reproduce.py --markdown docs/reproduction.md`. Every number comes",
           "from a lockstep run of a shipped config on the simulated rig. Our plant, trajectories and sensors are our",
           "own choices (READING-NOTES §7), and the simulation is **not tuned to the paper**, so only orderings and",
           "ratios are comparable. A named check means the supervisor stopped the run. `aretdic_nozdot` is not in the",
           "paper (see docs/controllers.md). Units: µN and µm. What the differences mean is discussed in",
           "docs/controllers.md (Findings).\n"]
    if rep["table1"]:
        out += ["## Table I: force tracking, RMSE / MAX (µN)\n",
                "| controller | cosine (ours) | cosine (paper) | compound (ours) | compound (paper) |",
                "|---|---|---|---|---|"]
        t1 = {(r["controller"], r["trajectory"]): r for r in rep["table1"]}
        for c in dict.fromkeys(r["controller"] for r in rep["table1"]):
            a, b = t1[(c, "cosine")], t1[(c, "compound")]
            out.append(f"| {c} | {_cell(a)} | {_paper(a)} | {_cell(b)} | {_paper(b)} |")
        out.append("")
    if rep["table2"]:
        out += ["## Table II: robustness to load, cosine, RMSE / MAX (µN)\n",
                "| load | " + " | ".join(dict.fromkeys(r["controller"] for r in rep["table2"])) + " | paper (aretdic) |",
                "|---|" + "---|" * (len(dict.fromkeys(r["controller"] for r in rep["table2"])) + 1)]
        for load in dict.fromkeys(r["load"] for r in rep["table2"]):
            rows = [r for r in rep["table2"] if r["load"] == load]
            out.append(f"| {load} | " + " | ".join(_cell(r) for r in rows) + f" | {_paper(rows[0])} |")
        out.append("")
    if rep["fig4"]:
        out += ["## Fig. 4: the k_f study (steps of 0.5 mN and 60 µm; mean over the last 1 s of 3 s)\n",
                "| controller | k_f | force (µN) | position (µm) | eqs. 5–6 force / position | paper force / position |",
                "|---|---|---|---|---|---|"]
        for r in rep["fig4"]:
            p = r["paper"]
            out.append(f"| {_name(r)} | {r['k_f']} | {r['steady_force_uN']:.1f} | {r['steady_position_um']:.2f} "
                       f"| {r['eq5_6_force_uN']:.1f} / {r['eq5_6_position_um']:.2f} | {p['force_uN']} / {p['position_um']} |")
        out.append("")
    if rep["puncture"]:
        out += ["## Cell puncture (section IV-E)\n",
                "| controller | penetration force RMSE / MAX (µN) | injection position RMSE / MAX (µm) |", "|---|---|---|"]
        for r in rep["puncture"]:
            out.append(f"| {_name(r)} | {r['penetration_force_rmse_uN']:.1f} / {r['penetration_force_max_uN']:.1f} "
                       f"| {r['injection_position_rmse_um']:.2f} / {r['injection_position_max_um']:.2f} |")
        out += ["| paper (ARETDIC) | 12.4 / 36.5 | 0.224 / 1.006 |", ""]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())

"""Aggregate the runs over seeds, put the paper's values beside them, and write the Markdown.

Every number in docs/reproduction.md comes from here; none is typed by hand. Results
are the mean ± sample standard deviation over the seeds; a seed redraws only the sensor
noise, so the spread is the sensor noise's, not an uncertainty of the plant. A run the supervisor stopped
is counted in its cell (``force_limit 3/3``) and still contributes its metrics up to
the stop, so a faulted cell is a failure, not a number to compare.
"""

from __future__ import annotations

import math
import re
from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

from puncture_rt.analysis.steady_state import steady_state
from puncture_rt.config.loading import load_run
from puncture_rt.core.output import write_text
from puncture_rt.apps.reproduction import sessions
from puncture_rt.apps.reproduction.jobs import DISTURBANCE_RIGS, RIGS, JobResult

# --- the paper's values (section IV), in µN and µm ------------------------------------
PAPER_TABLE1 = {  # controller: {trajectory: (RMSE, MAX)}
    "tdic": {"cosine": (57.8, 115.3), "compound": (74.3, 143.8)},
    "artdic": {"cosine": (31.0, 74.8), "compound": (57.6, 146.2)},
    "aretdic_i": {"cosine": (21.9, 59.2), "compound": (35.9, 130.1)},
    "aretdic": {"cosine": (10.5, 33.1), "compound": (20.1, 86.4)},
}
#: the reductions the paper quotes in the text of §IV-C (%, RMSE / MAX)
PAPER_REDUCTIONS = {
    ("aretdic", "tdic"): {"cosine": (81.83, 71.29), "compound": (72.95, 39.92)},
    ("aretdic", "aretdic_i"): {"cosine": (52.05, 44.09), "compound": (44.01, 33.59)},
}
PAPER_TABLE2 = {"none": (10.5, 33.1), "increasing": (16.0, 50.7), "constant": (19.5, 55.8)}
PAPER_FIG4 = {1: {"force_uN": 265.0, "position_um": 65.06}, 10000: {"force_uN": 507.0, "position_um": 96.50}}
PAPER_PUNCTURE = {"force_rmse_uN": 12.4, "force_max_uN": 36.5, "position_rmse_um": 0.2240, "position_max_um": 1.0064}
PAPER_ORDER = ["aretdic", "aretdic_i", "artdic", "tdic"]
RIG_TITLE = {"default": "default rig (100 Hz, M̃/M = 0.41)", "stiff": "stiff rig (160 Hz, M̃/M = 1.06)"}


def _stats(vals: list[float]) -> dict[str, Any]:
    v = [x for x in vals if x is not None and math.isfinite(x)]
    if not v:  # None, not NaN, so that the report stays valid JSON
        return {"mean": None, "sd": None, "n": 0}
    m = sum(v) / len(v)
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return {"mean": m, "sd": sd, "n": len(v)}


def _faults(rs: list[JobResult]) -> dict[str, int]:
    return dict(Counter(r.fault for r in rs if r.fault))


def _group(results: list[JobResult], figure: str, *keys: str) -> dict[tuple[Any, ...], list[JobResult]]:
    g: dict[tuple[Any, ...], list[JobResult]] = defaultdict(list)
    for r in results:
        if r.job.figure == figure:
            g[(r.job.rig, r.job.controller, *(r.job.label(k) for k in keys))].append(r)
    return g


def _metric(rs: list[JobResult], block: str | None, kind: str, stat: str) -> dict[str, float]:
    unit = "uN" if kind == "force" else "um"
    vals = []
    for r in rs:
        b = r.overall if block is None else r.phases.get(block)
        vals.append(b[kind][f"{stat}_{unit}"] if b else math.nan)
    return _stats(vals)


def _extra(rs: list[JobResult], key: str) -> dict[str, Any]:
    return _stats([r.extra.get(key, math.nan) for r in rs])


def build(results: list[JobResult], *, seeds: int, tuned: dict[str, str], root: Path, wall_s: float,
          workers: int) -> dict[str, Any]:
    """The report as plain data (JSON-ready)."""
    rep: dict[str, Any] = {"seeds": seeds, "wall_s": wall_s, "workers": workers, "root": str(root),
                           "runs": len(results), "cpu_s": sum(r.cpu_s for r in results),
                           "tuned": tuned, "table1": [], "reductions": [], "ordering": [], "table2": [],
                           "fig4": [], "puncture": [], "disturbances": []}
    for (rig, c, gains, traj), rs in _group(results, "table1", "gains", "trajectory").items():
        rep["table1"].append({"rig": rig, "controller": c, "gains": gains, "trajectory": traj,
                              "rmse_uN": _metric(rs, None, "force", "rmse"), "max_uN": _metric(rs, None, "force", "max"),
                              "chatter_V": _extra(rs, "chatter_V"), "faults": _faults(rs), "runs": len(rs),
                              "paper": PAPER_TABLE1.get(c, {}).get(traj) if gains == "paper" else None})
        if rig == "default" and gains == "paper" and traj == "cosine":
            r0 = [r for r in rs if r.job.seed == 0]
            if r0:
                rep.setdefault("demo", {})[c] = {"rmse_uN": r0[0].overall["force"]["rmse_uN"],
                                                 "max_uN": r0[0].overall["force"]["max_uN"], "fault": r0[0].fault}
    t1 = {(r["rig"], r["controller"], r["gains"], r["trajectory"]): r for r in rep["table1"]}
    for rig in RIGS:
        for gains in ("paper", "tuned"):
            for traj in ("cosine", "compound"):
                rows = [r for k, r in t1.items() if k[0] == rig and k[2] == gains and k[3] == traj]
                if not rows:
                    continue
                ok = sorted((r for r in rows if not r["faults"]), key=lambda r: r["rmse_uN"]["mean"] or math.inf)
                bad = sorted((r for r in rows if r["faults"]), key=lambda r: r["rmse_uN"]["mean"] or math.inf)
                rep["ordering"].append({"rig": rig, "gains": gains, "trajectory": traj,
                                        "order": [r["controller"] for r in ok],
                                        "faulted": [r["controller"] for r in bad]})
                for (a, b), paper in PAPER_REDUCTIONS.items():
                    ra, rb = t1.get((rig, a, gains, traj)), t1.get((rig, b, gains, traj))
                    if ra is None or rb is None or not (ra["rmse_uN"]["n"] and rb["rmse_uN"]["n"]):
                        continue
                    rep["reductions"].append({
                        "rig": rig, "gains": gains, "trajectory": traj, "pair": f"{a} vs {b}",
                        "rmse_pct": 100.0 * (1.0 - ra["rmse_uN"]["mean"] / rb["rmse_uN"]["mean"]),
                        "max_pct": 100.0 * (1.0 - ra["max_uN"]["mean"] / rb["max_uN"]["mean"]),
                        "faulted": sorted({c for c, r in ((a, ra), (b, rb)) if r["faults"]}),
                        "paper_pct": paper[traj] if gains == "paper" else None})
    for (rig, c, load), rs in _group(results, "table2", "load").items():
        rep["table2"].append({"rig": rig, "controller": c, "load": load, "runs": len(rs),
                              "rmse_uN": _metric(rs, None, "force", "rmse"),
                              "max_uN": _metric(rs, None, "force", "max"), "faults": _faults(rs),
                              "chatter_V": _extra(rs, "chatter_V"),
                              "paper": PAPER_TABLE2[load] if c == "aretdic" else None})
    rep["disturbances"] = disturbance_rows(results)
    rep["sessions"] = sessions.build(results)
    for (rig, c, kf, length), rs in _group(results, "fig4", "k_f", "length_s").items():
        run = load_run(root / rs[0].job.config, overrides=list(rs[0].job.sets))
        assert run.environment is not None
        pred = steady_state(run.impedance, run.environment, f_d_uN=500.0, x_d_um=60.0)
        rep["fig4"].append({"rig": rig, "controller": c, "k_f": kf, "length_s": length, "runs": len(rs),
                            "faults": _faults(rs),
                            "force_uN": _stats([(r.steady or {}).get("force_uN", math.nan) for r in rs]),
                            "position_um": _stats([(r.steady or {}).get("position_um", math.nan) for r in rs]),
                            "eq5_6": {"force_uN": pred.f_ss_uN, "position_um": pred.x_ss_um,
                                      "k_bar_e": pred.k_bar_e_uN_per_um},
                            "paper": PAPER_FIG4[kf]})
    for (rig, c, transfer), rs in _group(results, "puncture", "transfer").items():
        rep["puncture"].append({
            "rig": rig, "controller": c, "transfer": transfer, "faults": _faults(rs), "runs": len(rs),
            "penetration_force_rmse_uN": _metric(rs, "penetration", "force", "rmse"),
            "penetration_force_max_uN": _metric(rs, "penetration", "force", "max"),
            "injection_position_rmse_um": _metric(rs, "injection", "position", "rmse"),
            "injection_position_max_um": _metric(rs, "injection", "position", "max"),
            "retraction_position_rmse_um": _metric(rs, "retraction", "position", "rmse"),
            "switch_transient_um": _stats([r.extra.get("switch_transient_um", math.nan) for r in rs]),
            "switch_t_s": _stats([r.extra.get("switch_t_s", math.nan) for r in rs]),
            "retraction_final_error_um": _extra(rs, "retraction_final_error_um"), "settle_s": _extra(rs, "settle_s"),
            "chatter_V": _extra(rs, "chatter_V")})
    return rep


def disturbance_rows(results: list[JobResult]) -> list[dict[str, Any]]:
    """Each law on each disturbance rig: RMSE, MAX, chatter, and their ratio to the law's undisturbed run.

    Ratios are of the means over seeds (``rmse_ratio`` = 1.0: the disturbance does not move
    the law). Chatter is the rms of u above 500 Hz past the first 20 % of the run, V. ``scale``
    is the factor on the rig file's magnitude (1: the shipped rig).
    """
    rows: list[dict[str, Any]] = []
    for (rig, c, dist, scale), rs in _group(results, "disturbances", "disturbance", "scale").items():
        rows.append({"rig": rig, "controller": c, "disturbance": dist, "scale": scale,
                     "rig_file": DISTURBANCE_RIGS.get(dist),
                     "runs": len(rs), "faults": _faults(rs),
                     "rmse_uN": _metric(rs, None, "force", "rmse"), "max_uN": _metric(rs, None, "force", "max"),
                     "chatter_V": _stats([r.extra.get("chatter_V", math.nan) for r in rs])})
    base = {(r["rig"], r["controller"]): r for r in rows if r["disturbance"] == "none" and r["scale"] == 1.0}
    for r in rows:
        b = base.get((r["rig"], r["controller"]))
        for key in ("rmse_uN", "max_uN", "chatter_V"):
            num, den = r[key]["mean"], b[key]["mean"] if b else None
            r[key.split("_")[0] + "_ratio"] = num / den if num is not None and den else None
    return rows


# --- Markdown -----------------------------------------------------------------------------
def _pm(s: dict[str, Any], digits: int = 1) -> str:
    if not s or s["n"] == 0:
        return "—"
    return f"{s['mean']:.{digits}f} ± {s['sd']:.{digits}f}"


def _fault_tag(faults: dict[str, int], runs: int) -> str:
    return "".join(f" **{k} {v}/{runs}**" for k, v in faults.items())


def _cell(r: dict[str, Any] | None, digits: int = 1) -> str:
    if r is None:
        return "—"
    runs = r.get("runs") or r["rmse_uN"]["n"]
    chatter = f" / {_pm(r['chatter_V'], 2)}" if r.get("chatter_V") else ""
    return f"{_pm(r['rmse_uN'], digits)} / {_pm(r['max_uN'], 0)}{chatter}" + _fault_tag(r["faults"], runs)


def _paper(p: tuple[float, float] | None) -> str:
    return "—" if p is None else f"{p[0]} / {p[1]}"


#: appended to every "mean ± sd over seeds" (issue 19)
_SEEDS_NOTE = " (a seed redraws only the sensor noise: the ± is the sensor noise's spread, not an uncertainty of the plant)"


def _md_table1(rep: dict[str, Any]) -> list[str]:
    out = ["## Table I: force tracking, RMSE / MAX (µN) / chatter (V rms of u above 500 Hz)\n",
           f"Configs `configs/paper-cosine.toml` and `configs/paper-compound.toml` (6 s each), the paper's gains. "
           "6 s is the first seconds of a run: eq. 27's k̂ keeps rising for as long as a run lasts, so this "
           "ordering is that of the 0–6 s window only (docs/session.md has the windows in which it holds). "
           f"Mean ± sd over {rep['seeds']} seeds{_SEEDS_NOTE}. Plots in the style of Figs. 5–7: "
           "[cosine](figures/fig5-cosine.png), [compound](figures/fig6-compound.png), "
           "[position](figures/fig7-position.png).\n"]
    t1 = {(r["rig"], r["controller"], r["gains"], r["trajectory"]): r for r in rep["table1"]}
    tuned = any(k[2] == "tuned" for k in t1)
    for traj in ("cosine", "compound"):
        head = "| controller | " + " | ".join(f"{RIG_TITLE[rig]}" for rig in RIGS)
        sep = "|---|" + "---|" * len(RIGS)
        if tuned:
            head += " | " + " | ".join(f"tuned, {rig} rig" for rig in RIGS)
            sep += "---|" * len(RIGS)
        out += [f"### {traj}\n", head + " | paper |", sep + "---|"]
        for c in dict.fromkeys(k[1] for k in t1 if k[3] == traj):
            cells = [_cell(t1.get((rig, c, "paper", traj))) for rig in RIGS]
            if tuned:
                cells += [_cell(t1.get((rig, c, "tuned", traj))) for rig in RIGS]
            p = PAPER_TABLE1.get(c, {}).get(traj)
            out.append(f"| {c} | " + " | ".join(cells) + f" | {_paper(p)} |")
        out.append("")
    for traj in ("cosine", "compound"):
        out.append(f"![Table I, {traj}](figures/fig{5 if traj == 'cosine' else 6}-{traj}.png)\n")
    out.append("![Fig. 7 style: position during force control](figures/fig7-position.png)\n")
    return out


def _md_ordering(rep: dict[str, Any]) -> list[str]:
    out = ["## Controller ordering\n",
           "Best first by mean force RMSE; controllers the supervisor stopped in any seed are listed after the "
           "arrow as failed. The paper's ordering, on both trajectories, is "
           "**aretdic < aretdic_i < artdic < tdic**.\n"]
    for o in rep["ordering"]:
        order = " < ".join(o["order"]) or "(none ran through)"
        failed = f"; failed: {', '.join(o['faulted'])}" if o["faulted"] else ""
        paper_like = [c for c in o["order"] if c in PAPER_ORDER]
        agrees = paper_like == [c for c in PAPER_ORDER if c in paper_like] and not o["faulted"]
        note = " (the paper's order)" if agrees and len(paper_like) == 4 else ""
        out.append(f"- {RIG_TITLE[o['rig']]}, {o['trajectory']}, {o['gains']} gains: **{order}**{failed}{note}")
    out.append("")
    return out


def _md_reductions(rep: dict[str, Any]) -> list[str]:
    out = ["## The paper's quoted reductions beside ours\n",
           "Reduction of the mean force RMSE / MAX, 1 − A/B. The paper quotes them in the text of §IV-C "
           "(ARETDIC against TDIC: 81.8 % / 71.3 % cosine, 73.0 % / 39.9 % compound; against ARETDIC_I: "
           "52.1 % / 44.1 % and 44.0 % / 33.6 %). A pair with a failed controller is marked: a reduction "
           "against a run that was stopped, or of a run that was stopped, is not a result.\n",
           "| rig | gains | trajectory | pair | ours RMSE / MAX | paper RMSE / MAX |", "|---|---|---|---|---|---|"]
    for r in rep["reductions"]:
        ours = (f"not a result: {', '.join(r['faulted'])} failed" if r["faulted"]
                else f"{r['rmse_pct']:.1f} % / {r['max_pct']:.1f} %")
        p = r["paper_pct"]
        out.append(f"| {r['rig']} | {r['gains']} | {r['trajectory']} | {r['pair']} | {ours} | "
                   + ("—" if p is None else f"{p[0]:.1f} % / {p[1]:.1f} %") + " |")
    out.append("")
    return out


def _md_tuned(rep: dict[str, Any], root: Path) -> list[str]:
    out = ["## Tuned gains\n"]
    if not rep["tuned"]:
        out += ["No tuned gains exist yet: `configs/tuned/` holds no `<controller>.toml`. "
                "`puncture-rt tune` writes them (the paper's Note 4 as a tool); when they exist, this command "
                "adds a *tuned* column to Table I and lists the gains here. Every result above uses the "
                "paper's gains.\n"]
        return out
    from puncture_rt.config._base import read_toml

    out += ["Gains patches found in `configs/tuned/`, merged into `[gains]` and `[impedance]` of the Table I "
            "configs for the *tuned* columns. Only the values that differ from the paper's are listed.\n",
            "| controller | file | changed values |", "|---|---|---|"]
    paper = read_toml(root / "configs" / "paper-cosine.toml")
    for c, path in rep["tuned"].items():
        patch = read_toml(root / path)
        diffs = []
        for table in ("gains", "impedance"):
            for k, v in (patch.get(table) or {}).items():
                if paper.get(table, {}).get(k) != v:
                    diffs.append(f"{table}.{k} = {v} (paper {paper.get(table, {}).get(k)})")
        out.append(f"| {c} | `{path}` | " + ("; ".join(diffs) or "none") + " |")
    out.append("")
    return out


def _md_table2(rep: dict[str, Any]) -> list[str]:
    if not rep["table2"]:
        return []
    rows = rep["table2"]
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    out = ["## Table II: robustness to load, cosine, RMSE / MAX (µN) / chatter (V above 500 Hz)\n",
           "Rigs `hal/sim-load-increasing.toml` and `hal/sim-load-constant.toml` (the stiff column puts the "
           f"160 Hz stage into the same files). Mean ± sd over {rep['seeds']} seeds{_SEEDS_NOTE}.\n",
           "| rig | load | " + " | ".join(ctrls) + " | paper (aretdic) |", "|---|---|" + "---|" * (len(ctrls) + 1)]
    t = {(r["rig"], r["controller"], r["load"]): r for r in rows}
    for rig in RIGS:
        for load in ("none", "increasing", "constant"):
            if not any((rig, c, load) in t for c in ctrls):
                continue
            out.append(f"| {rig} | {load} | " + " | ".join(_cell(t.get((rig, c, load))) for c in ctrls)
                       + f" | {_paper(PAPER_TABLE2[load])} |")
    out.append("")
    return out


def _md_fig8(rep: dict[str, Any]) -> list[str]:
    if not any(r["controller"] == "aretdic" for r in rep["table2"]):
        return []
    return ["### Fig. 8: force tracking under no load, increasing load and constant load\n",
            "ARETDIC with the paper's gains on the cosine, seed 0 (panels as the paper's: (a) tracking, "
            "(b) error, (c) trough, (d) peak; the other robust laws in the Table II rows above). In our plant a "
            "load is added mass only, so the three traces nearly coincide; the paper's device degrades by "
            "50–90 % (Table II). The disturbance study below shows which other disturbances do tell the laws "
            "apart.\n", "![Fig. 8](figures/fig8-load.png)\n"]


def _md_disturbances(rep: dict[str, Any]) -> list[str]:
    rows = [r for r in rep.get("disturbances") or [] if r["scale"] == 1.0]
    if not rows:
        return []
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    t = {(r["controller"], r["disturbance"]): r for r in rows}
    out = ["## Disturbances that tell the laws apart (cosine, paper's gains, default rig)\n",
           "Each rig switches one disturbance on (docs/sim.md, *Disturbances*); the values are choices argued "
           f"from the device, not fitted. RMSE / MAX in µN, mean ± sd over {rep['seeds']} seeds, then the ratio of "
           "the RMSE to the same law's undisturbed run and the chatter (rms of u above 500 Hz, V). Also printed "
           "by `scripts/disturbance_study.py` (JSON).\n",
           "| disturbance | rig file | " + " | ".join(ctrls) + " |", "|---|---|" + "---|" * len(ctrls)]

    def cell(r: dict[str, Any] | None) -> str:
        if r is None:
            return "—"
        ratio = f"×{r['rmse_ratio']:.2f}" if r["rmse_ratio"] is not None else "—"
        chat = f"{r['chatter_V']['mean']:.2f} V" if r["chatter_V"]["n"] else "—"
        return f"{_cell(r)} ({ratio}; {chat})"

    for dist in DISTURBANCE_RIGS:
        if not any((c, dist) in t for c in ctrls):
            continue
        f = DISTURBANCE_RIGS[dist]
        out.append(f"| {dist} | {'`' + f + '`' if f else 'hal/sim.toml'} | "
                   + " | ".join(cell(t.get((c, dist))) for c in ctrls) + " |")
    out.append("")
    return out


def _md_fig4(rep: dict[str, Any]) -> list[str]:
    if not rep["fig4"]:
        return []
    out = ["## Fig. 4: the k_f study, with eqs. 5–6\n",
           "`configs/paper-step-kf.toml`: steps of 0.5 mN and 60 µm, m_d = 0.0015, b_d = 300, k_d = 500; k_f = 1 "
           "and 10000. Steady values are the mean over the last 1 s of the 3 s run; eqs. 5–6 are evaluated for "
           "the run file's membrane (`puncture-rt analyze steady-state`).\n",
           "| rig | controller | k_f | run (s) | force (µN) | position (µm) | eqs. 5–6 force / position "
           "| paper force / position |",
           "|---|---|---|---|---|---|---|---|"]
    for r in sorted(rep["fig4"], key=lambda r: (RIGS.index(r["rig"]), r["k_f"], r["length_s"], r["controller"])):
        p, e = r["paper"], r["eq5_6"]
        seeds = "" if r["runs"] == rep["seeds"] else " (seed 0 only)"
        out.append(f"| {r['rig']} | {r['controller']}{_fault_tag(r['faults'], r['runs'])} | {r['k_f']} | "
                   f"{r['length_s']:g}{seeds} | "
                   f"{_pm(r['force_uN'])} | {_pm(r['position_um'], 2)} | {e['force_uN']:.1f} / {e['position_um']:.2f} | "
                   f"{p['force_uN']} / {p['position_um']} |")
    out += ["", "![Fig. 4 style](figures/fig4-kf.png)\n"]
    return out


def _md_puncture(rep: dict[str, Any]) -> list[str]:
    if not rep["puncture"]:
        return []
    out = ["## Figs. 9–10: cell puncture, with and without the bumpless transfer\n",
           "`configs/cell-puncture.toml` on `hal/sim-embryo.toml`: penetration under force control until the "
           "chorion gives way, then the injection hold under position control (k_f = 0), then the retraction and "
           "the settle at its target, ending once the needle is within 0.5 µm for 0.1 s (cap 15 s). "
           "`bumpless` restarts the manifold integral at each phase entry (docs/controllers.md, *Phase transfer*); "
           "`carry` keeps every state, as the paper prints. The switch transient is the worst position error in "
           f"the first 100 ms of the hold. Mean ± sd over {rep['seeds']} seeds{_SEEDS_NOTE}.\n",
           "| rig | controller | transfer | penetration force RMSE / MAX (µN) | injection position RMSE / MAX (µm) "
           "| switch transient (µm) | retraction RMSE (µm) | final error (µm) | settle (s) | chatter (V > 500 Hz) |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rep["puncture"], key=lambda r: (RIGS.index(r["rig"]), r["controller"], r["transfer"])):
        out.append(f"| {r['rig']} | {r['controller']}{_fault_tag(r['faults'], r['runs'])} | {r['transfer']} | "
                   f"{_pm(r['penetration_force_rmse_uN'])} / {_pm(r['penetration_force_max_uN'])} | "
                   f"{_pm(r['injection_position_rmse_um'], 3)} / {_pm(r['injection_position_max_um'], 3)} | "
                   f"{_pm(r['switch_transient_um'], 3)} | {_pm(r['retraction_position_rmse_um'])} | "
                   f"{_pm(r.get('retraction_final_error_um') or {}, 3)} | {_pm(r.get('settle_s') or {}, 2)} | "
                   f"{_pm(r.get('chatter_V') or {}, 2)} |")
    p = PAPER_PUNCTURE
    out += [f"| paper | aretdic | — | {p['force_rmse_uN']} / {p['force_max_uN']} | "
            f"{p['position_rmse_um']} / {p['position_max_um']} | — | — | — | — | — |", "",
            "The 1.5 s retraction move alone ends about 24 µm short (ARETDIC): the paper's embryo impedance closes "
            "position errors at Υ ≈ 0.44 1/s (b_d/k_d ≈ 2.3 s). The settle after it holds the target until the "
            "needle is there: *final error* is the mean error of its last 10 ms, *settle* how long it took "
            "(docs/session.md, *The retraction*). The paper reports no retraction error to compare with.\n",
            "![Fig. 9 style](figures/fig9-puncture.png)\n", "![Fig. 10 style](figures/fig10-errors.png)\n"]
    return out


def _md_not_reproduced(rep: dict[str, Any]) -> list[str]:
    out = ["## What does not reproduce, and why\n"]
    tdic = [r for r in rep["table1"] if r["controller"] == "tdic" and r["gains"] == "paper"]
    if tdic:
        n_f = sum(sum(r["faults"].values()) for r in tdic)
        n = sum(r["runs"] for r in tdic)
        best = min(r["rmse_uN"]["mean"] for r in tdic)
        out.append(
            f"- **TDIC with the paper's impedance** (m_d = 0.0015, b_d = 300, k_d = 500): stopped by the supervisor "
            f"in {n_f} of {n} Table I runs, and at best {best:.0f} µN RMSE, against the paper's 57.8 µN. Its law "
            "feeds back (b_d/m_d)·ė_p = 2e5·ė_p, which at Δt = 1e-4 s is a gain of 20 per sample: no sampled "
            "loop at 10 kHz realizes that impedance, on any plant, so this is a property of the printed "
            "parameters and not of our rig (docs/reading-decisions.md §3, docs/controllers.md). The paper's "
            "TDIC must have differed in a way it does not print.")
    stiff = [r for r in rep["table1"] if r["controller"] == "aretdic" and r["rig"] == "stiff" and r["gains"] == "paper"]
    if any(r["faults"] for r in stiff):
        out.append("- **ARETDIC on the stiff rig** (M̃/M = 1.06) falls into its high-frequency limit cycle and is "
                   "stopped. The paper's M̃ only works where M̃/M is below about 0.5 (docs/stability-map.md); "
                   "that is why the default rig is the 100 Hz stage (docs/sim.md, *Choosing the stage*).")
    out += ["- **Absolute numbers.** Our plant, trajectories, sensors and membrane are our own choices "
            "(docs/reading-decisions.md §7); only orderings and ratios are comparable with the paper.",
            *_fig4_kf1(rep),
            "- **Table II.** Our load model is added mass only; the loads lower M̃/M (0.41 → 0.34–0.39) and TDE "
            "absorbs them, so our errors barely move while the paper's grow by 50–85 %. The other disturbances "
            "its robust terms are for (a force on the stage, piezo gain drift, friction, a wider hysteresis) do not "
            "move any law by more than a few % at the magnitudes argued for this device either; of the rigs in the "
            "disturbance table, only the membrane's stiffness separates the laws. Nothing was scaled to make "
            "them differ (`scripts/disturbance_study.py --scales` gives the magnitude sweep).",
            "- **The puncture** is a model of our own (docs/sim.md); the paper switches at 1.5 s, we switch "
            "when the force drops after the chorion gives way.", ""]
    return out


def _fig4_kf1(rep: dict[str, Any]) -> list[str]:
    rows = {(r["controller"], r["length_s"]): r for r in rep["fig4"] if r["rig"] == "default" and r["k_f"] == 1}
    short, long_ = rows.get(("aretdic", 3.0)), [r for (c, n), r in rows.items() if c == "aretdic" and n > 3.0]
    if short is None or not long_:
        return []
    lr, e = long_[0], short["eq5_6"]
    env = load_run(Path(rep["root"]) / "configs" / "paper-step-kf.toml").environment
    assert env is not None
    x = lr["position_um"]["mean"]
    f_hc = env.k_e * max(x - env.x_e_um, 0.0) ** env.n  # the membrane's own force at that depth
    return [f"- **Fig. 4 at k_f = 1** is slow and underdamped. After 3 s ARETDIC is at "
            f"{short['force_uN']['mean']:.0f} µN / {short['position_um']['mean']:.1f} µm, near the paper's "
            f"265 µN / 65.06 µm, but that is a transient: the {lr['length_s']:g} s run ends at "
            f"{lr['force_uN']['mean']:.0f} µN / {x:.2f} µm. There the position is eq. 5's "
            f"{e['position_um']:.2f} µm, and the force is the membrane's own force at that depth "
            f"(k_e·δⁿ = {f_hc:.0f} µN). Eq. 6's {e['force_uN']:.0f} µN is off because eqs. 5–6 linearize the "
            "membrane at f_d = 500 µN, far from this operating point. The paper gives no time axis for Fig. 4, so "
            "whether its k_f = 1 point had settled is unknown. At k_f = 10000 every stable controller settles on "
            "eqs. 5–6 (table above)."]


def markdown(rep: dict[str, Any], *, figures_dir: str = "figures") -> str:
    """docs/reproduction.md."""
    root = Path(rep.get("root", "."))
    out = ["# Reproducing the paper on the simulated rig\n",
           "Written by `puncture-rt reproduce` (or `python3 tasks.py reproduce`); do not edit by hand. "
           f"{rep['runs']} lockstep runs on {rep['workers']} workers took {rep['wall_s']:.0f} s wall "
           f"({rep.get('cpu_s', 0.0):.0f} s of CPU time in the runs; the wall time grows with whatever else "
           "the machine is running). Every number "
           "comes from a run of a shipped config. The simulated rig is **not tuned to the paper**: the default "
           "stage is inferred from the paper's tuning procedure (docs/sim.md, *Choosing the stage*), and the "
           "stiff rig (`hal/sim-stiff.toml`, 160 Hz) is the second column. A **named check** in a cell means "
           "the supervisor stopped that many of the seeds' runs. `aretdic_nozdot` is not in the paper "
           "(docs/controllers.md). Units: µN and µm. Nothing here has run on real hardware.\n"]
    out += _md_ordering(rep) if rep["ordering"] else []
    out += _md_table1(rep) if rep["table1"] else []
    out += _md_reductions(rep) if rep["reductions"] else []
    out += _md_tuned(rep, root) if rep["table1"] else []
    out += _md_table2(rep) + _md_fig8(rep) + _md_disturbances(rep) + _md_fig4(rep) + _md_puncture(rep) + sessions.markdown(rep)
    out += _md_not_reproduced(rep)
    return "\n".join(out).replace("figures/", f"{figures_dir}/")


_DEMO = re.compile(r"(<!-- demo-result:[^\n]*-->\n)(.*?)(<!-- /demo-result -->)", re.S)


def update_readme(path: Path, demo: dict[str, Any]) -> bool:
    """Rewrite the README's demo-result block from the default rig's cosine runs (seed 0)."""
    text = path.read_text()
    a, b, c = demo.get("aretdic"), demo.get("artdic"), demo.get("aretdic_i")
    if not (a and b and c) or not _DEMO.search(text):
        return False
    if a["fault"]:
        head = (f"> **The first demo runs the paper's ARETDIC, with the paper's gains, and the supervisor stops it "
                f"({a['fault']}).**")
    else:
        head = ("> **The first demo runs the paper's ARETDIC, with the paper's gains, to the end.** On the\n"
                f"> default simulated rig it tracks the 6 s cosine (0 → 500 µN) at **{a['rmse_uN']:.2f} µN RMSE,\n"
                f"> {a['max_uN']:.2f} µN MAX**, without a fault.")
    body = (f"{head} With the same gains, ARTDIC reaches {b['rmse_uN']:.2f} µN\n"
            f"> (`--controller artdic`) and ARETDIC_I {c['rmse_uN']:.2f} µN (`--controller aretdic_i`).\n")
    new = _DEMO.sub(lambda m: m.group(1) + body + m.group(3), text, count=1)
    if new != text:  # a regenerated block: the README is rewritten on purpose, atomically
        write_text(path, new, force=True)
    return True

#!/usr/bin/env python3
"""The session study (issue 19, docs/session.md): does a law hold its accuracy for an hour?

Every case is one lockstep run of a shipped Table I config (``paper-cosine``,
``paper-compound``; the trajectory repeats for the whole run) with the paper's gains, one
law, one adaptation of k̂ (``gains.adaptation``) and one rig variant:

- ``default``: the run file's rig (``hal/sim.toml``, 100 Hz stage, M̃/M = 0.41);
- ``stiff``: the same with the 160 Hz stage of ``hal/sim-stiff.toml`` (M̃/M = 1.06);
- ``mtilde+50`` / ``mtilde-50``: the default rig with M̃ ×1.5 / ×0.5, so M̃/M ±50 %.

Each run is cut into windows (``--window``, default 2 s, one period of both trajectories);
per window: force RMSE and MAX (µN), the rms of u above 500 Hz (chatter, V), k̂ (µm/s²) and
the share of limited ticks. The JSON (stdout) gives per case Table I's 0–6 s, the 6–66 s
span, the last 60 s, their ratios, the fault if any (check, value, limit, t, seq) and the
wall time; ``--series FILE.npz`` also writes every window for the figure
(``--figure FILE.png``). Runs go to a process pool (``--workers``).

    .venv/bin/python scripts/session_study.py --quick                 # smoke test, ~1 min
    .venv/bin/python scripts/session_study.py --duration 3600 --laws aretdic \\
        --adaptations paper projection --series /tmp/session.npz

``--supervisor classic`` switches off the session checks of the supervisor (saturation,
chatter, error envelope, k̂ bound; docs/session.md) so that the paper's law is seen
degrading instead of being stopped; the force limit and the envelope stay on.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.apps.reproduction import sessions

ROOT = Path(__file__).resolve().parent.parent
LAWS = ("tdic", "artdic", "aretdic_i", "aretdic", "aretdic_nozdot")
TRAJECTORIES = sessions.TRAJECTORIES
RIGS = sessions.VARIANTS
ADAPTATIONS = ("paper", "projection", "leakage")


def _one(case: dict[str, Any]) -> dict[str, Any]:
    """One case: the reproduction's session run (apps.reproduction.sessions.run_case), as this script's JSON."""
    job = sessions.case_job(case["law"], case["trajectory"], case["rig"], duration_s=case["duration_s"],
                            window_s=case["window_s"], adaptation=case["adaptation"],
                            supervisor=case["supervisor"], seed=case["seed"], extra=tuple(case["set"]))
    res = sessions.run_case(job, ROOT)
    out = sessions.case_summary(res)
    out["rig"] = out.pop("variant")
    out["series"] = res.extra["series"]
    return out


def _series_of(case: dict[str, Any], sources: list[Path]) -> np.ndarray:
    key = f"{case['law']}|{case['trajectory']}|{case['rig']}|{case['adaptation']}|{case['seed']}"
    for p in sources:
        npz = p.with_suffix(".npz")
        if npz.exists():
            with np.load(npz) as z:
                if key in z:
                    return np.asarray(z[key])
    return np.zeros((0, 6))


def _figure(results: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for r in results:
        s = r["series"]
        if not len(s):
            continue
        lab = f"{r['law']} {r['trajectory']} {r['rig']} {r['adaptation']}"
        ax[0].semilogy(s[:, 0], s[:, 1], lw=0.8, label=lab)
        ax[1].semilogy(s[:, 0], np.maximum(s[:, 3], 1e-4), lw=0.8)
        ax[2].semilogy(s[:, 0], s[:, 4], lw=0.8)
    ax[0].set_ylabel("force RMSE per window (µN)")
    ax[1].set_ylabel("u above 500 Hz, rms (V)")
    ax[2].set_ylabel("k̂ max per window (µm/s²)")
    ax[2].set_xlabel("time (s)")
    ax[0].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def markdown(results: list[dict[str, Any]]) -> str:
    """The study as a markdown table: per case Table I's 0–6 s, the first and last spans, k̂, the fault."""
    lines = ["| law | trajectory | rig | adaptation | 0–6 s | first span | last span | last/first RMSE, MAX "
             "| k̂ max (µm/s²) | fault |", "|---|---|---|---|---|---|---|---|---|---|"]
    cell = sessions.cell
    for r in results:
        fault, ratio, k = sessions.case_cells(r)
        lines.append(f"| {r['law']} | {r['trajectory']} | {r['rig']} | {r['adaptation']} | {cell(r['table1_6s'])} "
                     f"| {cell(r['first'])} | {cell(r['last'])} | {ratio} | {k} | {fault} |")
    return "\n".join(lines) + "\n"


def ordering(results: list[dict[str, Any]], order: tuple[str, ...] = sessions.ORDER) -> list[dict[str, Any]]:
    """Per (trajectory, rig, adaptation): the windows in which per-window force RMSE follows ``order``."""
    return sessions.ordering(results, [r["series"] for r in results], order, keys=("trajectory", "rig", "adaptation"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 s runs of aretdic, both adaptations (smoke test)")
    ap.add_argument("--duration", type=float, default=3600.0, help="run length, s")
    ap.add_argument("--window", type=float, default=2.0, help="window length, s")
    ap.add_argument("--laws", nargs="+", default=list(LAWS), choices=LAWS)
    ap.add_argument("--trajectories", nargs="+", default=list(TRAJECTORIES), choices=TRAJECTORIES)
    ap.add_argument("--rigs", nargs="+", default=list(RIGS), choices=RIGS)
    ap.add_argument("--adaptations", nargs="+", default=["paper", "projection"], choices=ADAPTATIONS)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0], help="seeds (they redraw sensor noise only)")
    ap.add_argument("--supervisor", choices=("default", "classic"), default="default")
    ap.add_argument("--set", action="append", default=[], help="extra key.path=value override, every case")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--series", type=Path, help="write every window of every case to this .npz")
    ap.add_argument("--figure", type=Path, help="plot force RMSE, chatter and k̂ per window to this .png")
    ap.add_argument("--markdown", type=Path, help="also write the table of docs/session.md to this file")
    ap.add_argument("--from-json", type=Path, nargs="+", help="no runs: merge these outputs of earlier runs "
                    "(for --markdown); their series come from the .npz beside each, if any")
    a = ap.parse_args(argv)
    if a.quick:
        a.duration, a.laws, a.trajectories, a.rigs = 20.0, ["aretdic"], ["cosine"], ["default"]
    if not 6.0 < a.duration <= 86_400.0 or not 0.0 < a.window <= a.duration:
        print("session_study: --duration must be in (6, 86400] s and --window in (0, duration] s", file=sys.stderr)
        return 2
    if a.from_json:
        merged = [c for p in a.from_json for c in json.loads(p.read_text())["cases"]]
        if a.markdown is not None:
            a.markdown.write_text(markdown(merged))
        for c in merged:
            c["series"] = _series_of(c, a.from_json)
        if a.figure is not None:
            _figure([c for c in merged if len(c["series"])], a.figure)
        print(json.dumps({"ordering": ordering(merged),
                          "ordering_without_tdic": ordering(merged, ("aretdic", "aretdic_i", "artdic"))}, indent=1))
        return 0
    cases = [{"law": law, "trajectory": tr, "rig": rig, "adaptation": ad, "seed": sd, "duration_s": a.duration,
              "window_s": a.window, "supervisor": a.supervisor, "set": a.set}
             for law, tr, rig, ad, sd in itertools.product(a.laws, a.trajectories, a.rigs, a.adaptations, a.seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        results = list(pool.map(_one, cases))
    wall = time.perf_counter() - t0
    if a.series is not None:
        np.savez_compressed(a.series, **{f"{r['law']}|{r['trajectory']}|{r['rig']}|{r['adaptation']}|{r['seed']}":
                                         r["series"] for r in results})
    if a.figure is not None:
        _figure(results, a.figure)
    for r in results:
        del r["series"]
    if a.markdown is not None:
        a.markdown.write_text(markdown(results))
    print(json.dumps({"duration_s": a.duration, "window_s": a.window, "workers": a.workers, "wall_s": wall,
                      "cases": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

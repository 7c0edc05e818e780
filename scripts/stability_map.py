#!/usr/bin/env python3
"""Stability map: each controller, with the paper's gains, over M̃/M on rigs of varied G and ωn.

The gains stay the paper's (M̃ = 0.105e-5 V·s²/µm and the rest of section IV-C). What
varies is the simulated stage: its static gain G (µm/V) and first resonance ωn, chosen
so that the true M = 1/(G·ωn²) puts the paper's M̃ at each requested ratio M̃/M. Every
G on the grid keeps the stroke feasible: G·(150 V − 10 V of hysteresis) ≥ 100 µm, the
largest position the shipped references ask for. Each cell is a lockstep run of the
cosine scenario (configs/paper-cosine.toml) on a copy of hal/sim.toml in which only
``sim.stage.static_gain_um_per_V`` and ``sim.stage.resonance_hz`` change.

It prints JSON, and with ``--docs`` writes docs/stability-map.png (a heat map per
controller: force RMSE, faults marked) and docs/stability-map.md (the table). Runs go
over a local process pool (``--workers``, default: all cores). This is the evidence for
the choice of the default stage in docs/sim.md.

    .venv/bin/python scripts/stability_map.py --docs                  # default grid, 6 s runs
    .venv/bin/python scripts/stability_map.py --duration 2 --gains 1.0 --ratios 0.3,0.5,0.7
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.analysis.metrics import running_samples
from puncture_rt.config._base import apply_overrides, validate
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import LoadedConfig, resolve
from puncture_rt.config.rig import RigConfig
from puncture_rt.run.clocks.lockstep import simulate

ROOT = Path(__file__).resolve().parent.parent
STROKE_NEEDED_UM = 100.0    # the largest position the shipped references command (paper-cosine: 0 → 100 µm)
USABLE_V = 150.0 - 10.0     # amplifier maximum less the Bouc–Wen h bound A/(β+γ) = 10 V
DEFAULT_RATIOS = "0.2,0.3,0.4,0.5,0.6,0.8,1.06"
DEFAULT_GAINS = "0.75,1.0,1.5"


def _stage_for(G_um_per_V: float, ratio: float, M_tilde: float) -> float:
    """The resonance (Hz) that puts M̃/M at ``ratio`` for static gain G: M = 1/(G·ωn²)."""
    M = M_tilde / ratio
    return math.sqrt(1.0 / (G_um_per_V * M)) / (2.0 * math.pi)


def _rig(rig_file: Path, G: float, f_hz: float) -> RigConfig:
    with rig_file.open("rb") as fh:
        data = tomllib.load(fh)
    sets = [f"sim.stage.static_gain_um_per_V={G!r}", f"sim.stage.resonance_hz={f_hz!r}"]
    return validate(RigConfig, apply_overrides(data, sets, source="stability_map"), source="stability_map")


def _hf_rms(u: np.ndarray, dt_s: float, above_hz: float = 500.0) -> float:
    """rms of the part of u above ``above_hz`` (Parseval on the one-sided spectrum), V."""
    du = u - u.mean()
    spec = np.abs(np.fft.rfft(du)) / len(du)
    freq = np.fft.rfftfreq(len(du), dt_s)
    hi = freq > above_hz
    return float(np.sqrt(2.0 * np.sum(spec[hi] ** 2))) if hi.any() else 0.0


def _one(job: dict[str, Any]) -> dict[str, Any]:
    base = resolve(job["config"])
    rig = _rig(Path(job["rig"]), job["G_um_per_V"], job["resonance_hz"])
    cfg = LoadedConfig(run=base.run, rig=rig, run_source=base.run_source, rig_source="stability_map")
    res = simulate(cfg, controller=ControllerName(job["controller"]), duration_s=job["duration_s"])
    s = running_samples(res.samples)
    o = res.summary["overall"]
    fault = (res.summary["fault"] or {}).get("check")
    u = s["u_v"][len(s) // 5:]  # past the start transient
    return {**{k: v for k, v in job.items() if k not in ("config", "rig")},
            "force_rmse_uN": o["force"]["rmse_uN"], "force_max_uN": o["force"]["max_uN"],
            "fault": fault, "ran_s": float(s["t_s"][-1]) if len(s) else 0.0,
            "u_above_500Hz_rms_V": _hf_rms(u, cfg.run.gains.dt_s) if len(u) > 16 else None}


def _jobs(args: argparse.Namespace, M_tilde: float) -> list[dict[str, Any]]:
    jobs = []
    for c in args.controllers.split(","):
        for G in (float(g) for g in args.gains.split(",")):
            if G * USABLE_V < STROKE_NEEDED_UM:
                raise SystemExit(f"stability_map: G = {G} µm/V cannot reach {STROKE_NEEDED_UM} µm within "
                                 f"{USABLE_V:.0f} V; choose G ≥ {STROKE_NEEDED_UM / USABLE_V:.2f}")
            for r in (float(x) for x in args.ratios.split(",")):
                jobs.append({"controller": c, "G_um_per_V": G, "M_tilde_over_M": r,
                             "M_true": M_tilde / r, "resonance_hz": _stage_for(G, r, M_tilde),
                             "duration_s": args.duration, "config": args.config, "rig": args.rig})
    return jobs


def _label(r: dict[str, Any]) -> str:
    cell = f"{r['force_rmse_uN']:.1f} / {r['force_max_uN']:.0f}"
    return cell + (f" **{r['fault']}**" if r["fault"] else "")


def _markdown(rep: dict[str, Any]) -> str:
    rows: list[dict[str, Any]] = rep["rows"]
    ratios = sorted({r["M_tilde_over_M"] for r in rows})
    gains = sorted({r["G_um_per_V"] for r in rows})
    out = ["# Stability map: the paper's gains over M̃/M\n",
           f"Written by `.venv/bin/python scripts/stability_map.py --docs --duration {rep['duration_s']:g}` "
           f"({rep['wall_s']:.0f} s on {rep['workers']} workers). Every cell is a lockstep run of "
           "`configs/paper-cosine.toml` (cosine 0 → 500 µN, seed 0, the paper's gains unchanged, "
           f"M̃ = {rep['M_tilde']:.3e} V·s²/µm) for {rep['duration_s']:g} s on a copy of `hal/sim.toml` in which "
           "only the stage's static gain G and first resonance change, chosen so that the true "
           "M = 1/(G·ωn²) gives the column's M̃/M. Every G keeps the stroke feasible "
           f"(G·{USABLE_V:.0f} V ≥ {STROKE_NEEDED_UM:.0f} µm). Cells: force RMSE / MAX in µN over the run; a "
           "**named check** means the supervisor stopped the run there. `u>500 Hz` is the rms of the command "
           "above 500 Hz (V), which measures chatter. How the default stage was chosen from this map: "
           "docs/sim.md (*Choosing the stage*).\n",
           "![stability map](stability-map.png)\n"]
    for c in dict.fromkeys(r["controller"] for r in rows):
        out += [f"## {c}\n", "| G (µm/V) | " + " | ".join(f"M̃/M = {x:g}" for x in ratios) + " |",
                "|---|" + "---|" * len(ratios)]
        for G in gains:
            cells = []
            for x in ratios:
                r = next(r for r in rows if r["controller"] == c and r["G_um_per_V"] == G
                         and r["M_tilde_over_M"] == x)
                hf = r["u_above_500Hz_rms_V"]
                cells.append(f"{_label(r)} ({r['resonance_hz']:.0f} Hz; u>500 Hz {hf:.2g} V)" if hf is not None
                             else f"{_label(r)} ({r['resonance_hz']:.0f} Hz)")
            out.append(f"| {G:g} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def _plot(rep: dict[str, Any], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows: list[dict[str, Any]] = rep["rows"]
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    ratios = sorted({r["M_tilde_over_M"] for r in rows})
    gains = sorted({r["G_um_per_V"] for r in rows})
    fig, axes = plt.subplots(len(ctrls), 1, figsize=(1.3 * len(ratios) + 2.5, 1.0 * len(gains) * len(ctrls) + 1.5),
                             squeeze=False, constrained_layout=True)
    vmin, vmax = 0.5, math.log10(1500.0)
    im = None
    for ax, c in zip(axes[:, 0], ctrls):
        grid = np.full((len(gains), len(ratios)), np.nan)
        for r in rows:
            if r["controller"] != c:
                continue
            i, j = gains.index(r["G_um_per_V"]), ratios.index(r["M_tilde_over_M"])
            grid[i, j] = math.log10(max(r["force_rmse_uN"], 1e-3))
            txt = f"{r['force_rmse_uN']:.0f}" if r["force_rmse_uN"] >= 10 else f"{r['force_rmse_uN']:.1f}"
            ax.text(j, i, txt + ("\n" + r["fault"] if r["fault"] else ""), ha="center", va="center",
                    fontsize=7, color="white" if r["fault"] else "black")
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis_r", vmin=vmin, vmax=vmax)
        for r in rows:
            if r["controller"] == c and r["fault"]:
                i, j = gains.index(r["G_um_per_V"]), ratios.index(r["M_tilde_over_M"])
                ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="//", edgecolor="red", lw=0))
        ax.set_xticks(range(len(ratios)), [f"{x:g}" for x in ratios])
        ax.set_yticks(range(len(gains)), [f"{g:g}" for g in gains])
        ax.set_ylabel("G (µm/V)")
        ax.set_title(f"{c}: force RMSE (µN), paper's gains; red hatch = supervisor fault", fontsize=9)
    axes[-1, 0].set_xlabel("M̃/M  (M = 1/(G·ωn²), M̃ = 0.105e-5)")
    if im is not None:
        fig.colorbar(im, ax=axes[:, 0].tolist(), label="log10 force RMSE (µN)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    """Run the map, print JSON, optionally write docs/stability-map.{md,png}."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "paper-cosine.toml"))
    ap.add_argument("--rig", default=str(ROOT / "hal" / "sim.toml"), help="rig file whose stage is varied")
    ap.add_argument("--duration", type=float, default=6.0, help="seconds per run")
    ap.add_argument("--ratios", default=DEFAULT_RATIOS, help="M̃/M values (comma-separated)")
    ap.add_argument("--gains", default=DEFAULT_GAINS, help="static gains G, µm/V (comma-separated)")
    ap.add_argument("--controllers", default=",".join(c.value for c in ControllerName))
    ap.add_argument("--workers", type=int, default=None, help="process-pool size (default: all cores)")
    ap.add_argument("--docs", action="store_true", help="write docs/stability-map.md and docs/stability-map.png")
    args = ap.parse_args()
    M_tilde = resolve(args.config).run.gains.M_tilde
    jobs = _jobs(args, M_tilde)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        rows = []
        for r in pool.map(_one, jobs):
            rows.append(r)
            print(json.dumps(r), file=sys.stderr, flush=True)
    import os
    rep = {"config": args.config, "duration_s": args.duration, "M_tilde": M_tilde,
           "workers": args.workers or os.cpu_count(), "wall_s": time.perf_counter() - t0, "rows": rows}
    print(json.dumps(rep, indent=2))
    if args.docs:
        (ROOT / "docs" / "stability-map.md").write_text(_markdown(rep))
        _plot(rep, ROOT / "docs" / "stability-map.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())

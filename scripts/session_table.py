#!/usr/bin/env python3
"""The per-embryo table of a puncture session (issue 19, item 6; docs/session.md, *A puncture session*).

Runs ``configs/puncture-session.toml`` in lockstep (``simulate``) once per law, and prints JSON:
per law the final state, the fault if any, the wall time and the per-embryo summary of
:mod:`puncture_rt.analysis.session` (give-way time, force and depth; injection-hold RMSE;
retraction RMSE, final error and settle time). ``--markdown FILE`` writes the tables docs/session.md
shows (the first law's per embryo, and one line per law); the docs are this output, not typed.

    .venv/bin/python scripts/session_table.py --embryos 20 --markdown /tmp/session-table.md
    .venv/bin/python scripts/session_table.py --embryos 20 --laws all
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

import numpy as np  # noqa: E402

from puncture_rt.blocks.supervisor import CHATTER_MS, Supervisor, supervisor_observe  # noqa: E402
from puncture_rt.config.laws import names as law_names  # noqa: E402
from puncture_rt.core.compile import jit  # noqa: E402
from puncture_rt.core.lifecycle import State  # noqa: E402
from puncture_rt.config.loading import resolve  # noqa: E402
from puncture_rt.run.clocks.lockstep import simulate  # noqa: E402

CONFIG = ROOT / "configs" / "puncture-session.toml"


@jit.njit
def _chatter_peak_ms(st: np.ndarray, pr: np.ndarray, u_V: np.ndarray) -> float:
    """The highest mean square the supervisor's chatter check reached over ``u_V`` (V²)."""
    best = 0.0
    for k in range(u_V.shape[0]):
        supervisor_observe(st, pr, u_V[k], False, 0.0, 0.0)  # the check's own filter, state in st
        if st[CHATTER_MS] > best:
            best = st[CHATTER_MS]
    return best


def chatter_peak_V(cfg: Any, samples: np.ndarray) -> float:
    """Peak of the supervisor's chatter measure (rms of u above the cut-off over its window), V.

    The run's own :class:`Supervisor`, fed the recorded command of the RUNNING samples (the
    ticks it observes): the margin to ``chatter_max_V``.
    """
    u_V = samples["u_v"][samples["state"] == int(State.RUNNING)]
    sup = Supervisor(cfg.run.supervisor, cfg.rig, cfg.run.gains.dt_s)
    sup.on_activate(float(u_V[0]) if len(u_V) else 0.0)
    return float(np.sqrt(_chatter_peak_ms(sup.state, sup.params, np.ascontiguousarray(u_V, dtype=np.float64))))


def _one(law: str, embryos: int, seed: int) -> dict[str, Any]:
    cfg = resolve(CONFIG, overrides=[f"scenario.repeat={embryos}", f"seed={seed}", f"controller={law}",
                                     "recording.enabled=false", "telemetry.enabled=false"])
    t0 = time.perf_counter()
    res = simulate(cfg)
    s = res.summary
    pen = [m.force.rmse_uN for name, m in s.phases.items() if name.startswith("penetration")
           and m.force.rmse_uN is not None]
    return {"penetration_force_rmse_uN": {"mean": float(np.mean(pen)), "worst": max(pen)} if pen else None,
            "chatter_peak_V": chatter_peak_V(cfg, res.samples) if len(res.samples) else None,
            "chatter_max_V": cfg.run.supervisor.chatter_max_V,
            "law": law, "embryos": embryos, "seed": seed, "final_state": s.final_state,
            "fault": None if s.fault is None else s.fault.line(), "wall_s": time.perf_counter() - t0,
            "simulated_s": s.overall.duration_s if s.overall is not None else 0.0,
            "session": None if s.session is None else s.session.model_dump(mode="python")}


def _f(v: float | None, p: int) -> str:
    return "—" if v is None else f"{v:.{p}f}"


def markdown(rows: list[dict[str, Any]]) -> str:
    """The per-embryo table of the first law, then one line per law."""
    first = rows[0]
    out = [f"Per embryo, `{first['law']}`, {first['embryos']} embryos, seed {first['seed']} "
           f"(`scripts/session_table.py`):", "",
           "| embryo | give-way t (s) | in phase (s) | force (µN) | depth (µm) | gave way | hold RMSE (µm) "
           "| retraction RMSE (µm) | final error (µm) | settle (s) |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for e in (first["session"] or {}).get("embryos", []):
        gw = "—" if e["gave_way"] is None else ("yes" if e["gave_way"] else "**no**")
        out.append(f"| {e['embryo']} | {_f(e['give_way_t_s'], 3)} | {_f(e['give_way_in_phase_s'], 3)} | "
                   f"{_f(e['give_way_force_uN'], 1)} | {_f(e['give_way_depth_um'], 2)} | {gw} | "
                   f"{_f(e['injection_rmse_um'], 3)} | {_f(e['retraction_rmse_um'], 2)} | "
                   f"{_f(e['retraction_final_error_um'], 3)} | {_f(e['settle_s'], 2)} |")
    out += ["", "Per law (same dish, same seed):", "",
            "| law | final state | gave way | final error ≤ 1 µm | worst final error (µm) "
            "| penetration force RMSE, mean / worst (µN) | peak chatter (V) | simulated (s) | wall (s) |",
            "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        sess = r["session"] or {"embryos": [], "gave_way": 0, "within_final_error": 0}
        errs = [abs(e["retraction_final_error_um"]) for e in sess["embryos"]
                if e["retraction_final_error_um"] is not None]
        state = r["final_state"] + (f" ({r['fault']})" if r["fault"] else "")
        p = r["penetration_force_rmse_uN"]
        pen = "—" if p is None else f"{p['mean']:.2f} / {p['worst']:.1f}"
        out.append(f"| {r['law']} | {state} | {sess['gave_way']}/{len(sess['embryos'])} | "
                   f"{sess['within_final_error']}/{len(sess['embryos'])} | {_f(max(errs) if errs else None, 3)} | "
                   f"{pen} | {_f(r['chatter_peak_V'], 2)} | {r['simulated_s']:.1f} | {r['wall_s']:.1f} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--embryos", type=int, default=20, help="embryos in the session (scenario.repeat)")
    ap.add_argument("--laws", nargs="+", default=["aretdic"], help="laws to run, or 'all' (config laws)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--markdown", type=Path, help="write the docs tables here")
    a = ap.parse_args(argv)
    laws = law_names() if a.laws == ["all"] else a.laws
    if "aretdic" in laws:  # the paper's law first: its per-embryo table is the docs'
        laws = ["aretdic"] + [x for x in laws if x != "aretdic"]
    rows = [_one(law, a.embryos, a.seed) for law in laws]
    print(json.dumps(rows, indent=1))
    if a.markdown is not None:
        a.markdown.write_text(markdown(rows), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

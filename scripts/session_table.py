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

from puncture_rt.config.laws import names as law_names  # noqa: E402
from puncture_rt.config.loading import resolve  # noqa: E402
from puncture_rt.run.clocks.lockstep import simulate  # noqa: E402

CONFIG = ROOT / "configs" / "puncture-session.toml"


def _one(law: str, embryos: int, seed: int) -> dict[str, Any]:
    cfg = resolve(CONFIG, overrides=[f"scenario.repeat={embryos}", f"seed={seed}", f"controller={law}",
                                     "recording.enabled=false", "telemetry.enabled=false"])
    t0 = time.perf_counter()
    res = simulate(cfg)
    s = res.summary
    return {"law": law, "embryos": embryos, "seed": seed, "final_state": s.final_state,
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
            "| law | final state | gave way | final error ≤ 1 µm | worst final error (µm) | simulated (s) | wall (s) |",
            "|---|---|---|---|---|---|---|"]
    for r in rows:
        sess = r["session"] or {"embryos": [], "gave_way": 0, "within_final_error": 0}
        errs = [abs(e["retraction_final_error_um"]) for e in sess["embryos"]
                if e["retraction_final_error_um"] is not None]
        state = r["final_state"] + (f" ({r['fault']})" if r["fault"] else "")
        out.append(f"| {r['law']} | {state} | {sess['gave_way']}/{len(sess['embryos'])} | "
                   f"{sess['within_final_error']}/{len(sess['embryos'])} | {_f(max(errs) if errs else None, 3)} | "
                   f"{r['simulated_s']:.1f} | {r['wall_s']:.1f} |")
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

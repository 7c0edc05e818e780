"""The default rig runs the paper's ARETDIC to the end; the stiff rig is where it fails (docs/sim.md)."""

from __future__ import annotations

from pathlib import Path

from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.run.clocks.lockstep import simulate

ROOT = Path(__file__).resolve().parent.parent


def test_demo_runs_the_papers_aretdic_to_the_end() -> None:
    """`python3 tasks.py demo` = `simulate` with the embedded defaults: ARETDIC, paper's gains, 6 s cosine."""
    cfg = resolve(None)
    assert cfg.run.controller == ControllerName.ARETDIC and cfg.run.gains.M_tilde == 0.105e-5
    res = simulate(cfg)
    assert res.summary["fault"] is None and res.summary["final_state"] == "finished"
    assert res.summary["overall"]["force"]["rmse_uN"] < 12.0  # 9.30 µN measured (seed 0)


def test_stiff_rig_is_where_the_papers_aretdic_fails() -> None:
    cfg = resolve(ROOT / "configs" / "paper-cosine.toml", rig_path=ROOT / "hal" / "sim-stiff.toml")
    res = simulate(cfg, controller=ControllerName.ARETDIC, duration_s=3.0)
    assert res.summary["fault"] is not None  # the limit cycle of docs/controllers.md (M̃/M = 1.06)
    ok = simulate(cfg, controller=ControllerName.ARETDIC_I, duration_s=3.0)
    assert ok.summary["fault"] is None  # the same gains without σ = z + z(t−Δt) carry on

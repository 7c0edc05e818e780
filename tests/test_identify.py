"""``identify``: the step experiment recovers the simulated stage's G, ωn, ζ and M within 5 %."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config.loading import LoadedConfig, resolve
from puncture_rt.apps.tuning.identify import IdentificationError, identify, out_of_contact

ROOT = Path(__file__).resolve().parents[1]
# the stage alone: not the loads (another mass), nor the sim-dist-* rigs, whose gain drift,
# stage force or friction the step experiment takes for the stage's (G, ζ off by 5-100 %)
RIGS = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "hal").glob("sim*.toml")
              if "embryo" not in p.name and "load" not in p.name and "dist" not in p.name)


def _cfg(rig: str, seed: int = 0) -> LoadedConfig:
    c = resolve(ROOT / "configs" / "paper-cosine.toml", rig_path=ROOT / rig, overrides=[f"seed={seed}"])
    return LoadedConfig(run=c.run, rig=out_of_contact(c.rig), run_source=c.run_source, rig_source=c.rig_source)


@pytest.mark.parametrize("rig", RIGS)
@pytest.mark.parametrize("seed", [0, 3])
def test_estimate_within_5_percent_of_the_rig_file(rig: str, seed: int) -> None:
    cfg = _cfg(rig, seed)
    st = cfg.rig.sim.stage  # type: ignore[union-attr]
    est = identify(cfg)
    m_true = 1.0 / (st.static_gain_um_per_V * (2 * math.pi * st.resonance_hz) ** 2)
    assert est.static_gain_um_per_V == pytest.approx(st.static_gain_um_per_V, rel=0.05)
    assert est.resonance_hz == pytest.approx(st.resonance_hz, rel=0.05)
    assert est.damping_ratio == pytest.approx(st.damping_ratio, rel=0.05)
    assert est.M == pytest.approx(m_true, rel=0.05)


def test_contact_stops_the_experiment() -> None:
    c = resolve(ROOT / "configs" / "paper-cosine.toml")   # membrane at x = 0: the stage pushes into it
    with pytest.raises(IdentificationError, match="contact"):
        identify(c)


def test_supervisor_limit_stops_it() -> None:
    cfg = _cfg("hal/sim.toml")
    run = cfg.run.model_copy(update={"supervisor": cfg.run.supervisor.model_copy(update={"position_max_um": 30.0})})
    with pytest.raises(IdentificationError, match="position_envelope"):
        identify(LoadedConfig(run=run, rig=cfg.rig, run_source="", rig_source=""))


def test_cli_json_and_bad_step() -> None:
    r = CliRunner().invoke(app, ["identify", str(ROOT / "configs" / "paper-cosine.toml"), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["M"] == pytest.approx(d["rig_file"]["M"], rel=0.05)
    r = CliRunner().invoke(app, ["identify", "--step-v", "-1"])
    assert r.exit_code == 2 and "--step-v" in r.output

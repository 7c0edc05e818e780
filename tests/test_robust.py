"""The robust tune (issue 19 item 4): its spec, plant sets, objective and constraints, staircases, never-worse rule, CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.apps.sweep.runner import Outcome
from puncture_rt.apps.tuning.objective import FAULT_COST, Limits, quantile, robust_score
from puncture_rt.apps.tuning.patch import WorseThanStartError, check_never_worse
from puncture_rt.apps.tuning.plants import draw_plants, read_loads
from puncture_rt.apps.tuning.robust_spec import DEFAULT_LOADS, PlantSet, RobustSpec, load_robust_spec
from puncture_rt.apps.tuning.space import ALPHA, M_TILDE, P, RHO
from puncture_rt.apps.tuning.staircase import paper_stairs
from puncture_rt.cli.main import app
from puncture_rt.config.loading import load_rig

ROOT = Path(__file__).resolve().parents[1]
COSINE = ROOT / "configs" / "paper-cosine.toml"
SHIPPED_SPEC = ROOT / "configs" / "tuned" / "robust-spec.toml"
LIM = Limits(chatter_cap_V=2.0, k_hat_drift_max=0.05, check_k_hat=True, quantile=1.0, max_weight=0.2)


def _o(rmse: float, *, hf: float = 1.0, fault: str | None = None, drift: float = 0.0, ran: float = 1.0,
       name: str = "r") -> Outcome:
    return Outcome(0, name, 0, "aretdic", rmse, 3 * rmse, 0.0, hf, fault, ran if fault else None, ran, 1.0, 0.0,
                   m_tilde=1e-6, k_hat_end=100.0, k_hat_drift=drift)


def small_spec(tmp_path: Path, **over: object) -> Path:
    """A spec of 2 + 2 plants, 0.3 s windows, two loads: seconds, not minutes."""
    lines = ["plants = 2", "held_out = 2", f"window_s = {over.get('window_s', 0.3)}",
             f'trajectories = ["{ROOT / "configs" / "paper-cosine.toml"}", "{ROOT / "configs" / "paper-compound.toml"}"]',
             "[plant_set]", f'loads = ["{ROOT / "hal" / "sim.toml"}", "{ROOT / "hal" / "sim-load-constant.toml"}"]',
             "[constraints]", "k_hat_drift_max = 1000.0"]
    p = tmp_path / "spec.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


# ----------------------------------------------------------------------------- spec
def test_shipped_spec_is_the_defaults_with_its_paths() -> None:
    shipped = load_robust_spec(SHIPPED_SPEC)
    default = RobustSpec()
    assert shipped.model_dump(exclude={"trajectories", "plant_set"}) == default.model_dump(
        exclude={"trajectories", "plant_set"})
    assert [Path(t).name for t in shipped.trajectories] == default.trajectories
    assert [Path(ld).name for ld in shipped.plant_set.loads] == list(DEFAULT_LOADS)
    for name in shipped.plant_set.loads:   # the defaults resolve beside CONFIG's rig file: hal/
        assert (SHIPPED_SPEC.parent / name).resolve() == (ROOT / "hal" / Path(name).name).resolve()
    assert shipped.window_s >= 20.0 and shipped.objective.quantile == 1.0


@pytest.mark.parametrize("text, field", [("plants = 0", "plants"), ("window_s = -1", "window_s"),
                                         ("bogus = 1", "bogus"), ("[plant_set]\nresonance_hz = [160.0, 80.0]",
                                                                  "resonance_hz")])
def test_bad_spec_is_one_line_exit_2(tmp_path: Path, text: str, field: str) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(text + "\n")
    r = CliRunner().invoke(app, ["tune", str(COSINE), "--spec", str(spec), "--out", str(tmp_path / "t.toml")])
    assert r.exit_code == 2, r.output
    assert field in r.output and "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "t.toml").exists()


@pytest.mark.parametrize("args", [["--seeds", "2"], ["--chatter-weight", "5"], ["--M", "1e-6"],
                                  ["--rig", str(ROOT / "hal" / "sim.toml"), "--rig", str(ROOT / "hal" / "sim-stiff.toml")],
                                  ["--spec", "/nonexistent/spec.toml"]])
def test_robust_refuses_options_it_does_not_take(tmp_path: Path, args: list[str]) -> None:
    r = CliRunner().invoke(app, ["tune", str(COSINE), "--out", str(tmp_path / "t.toml"), *args])
    assert r.exit_code == 2, r.output
    assert len(r.output.strip().splitlines()) == 1 and not (tmp_path / "t.toml").exists()


# ----------------------------------------------------------------------------- plants
def test_plants_are_drawn_from_the_seed_in_the_ranges_and_held_out_is_disjoint() -> None:
    ps = PlantSet()
    loads = list(DEFAULT_LOADS)
    a, held = draw_plants(ps, seed=3, tuning=12, held_out=12, loads=loads)
    b, held_b = draw_plants(ps, seed=3, tuning=12, held_out=12, loads=loads)
    c, _ = draw_plants(ps, seed=4, tuning=12, held_out=12, loads=loads)
    assert a == b and held == held_b and a != c
    assert not {(p.resonance_hz, p.k_e_scale, p.noise_scale) for p in a} & {
        (p.resonance_hz, p.k_e_scale, p.noise_scale) for p in held}
    for p in a + held:
        assert 80.0 <= p.resonance_hz <= 160.0 and 0.7 <= p.k_e_scale <= 1.3 and 1.0 <= p.noise_scale <= 3.0
    # a Latin hypercube: one resonance in each twelfth of [80, 160] Hz
    assert sorted(int((p.resonance_hz - 80.0) / (80.0 / 12)) for p in a) == list(range(12))
    assert {p.load for p in a} == set(loads)   # every load, in turn


def test_a_plant_is_the_nominal_rig_with_its_draws_and_its_loads_tables() -> None:
    nominal = load_rig(ROOT / "hal" / "sim.toml")
    loads = read_loads(["sim-load-constant.toml"], ROOT / "hal")
    p = draw_plants(PlantSet(loads=["sim-load-constant.toml"]), seed=0, tuning=1, held_out=1,
                    loads=list(loads))[0][0]
    patch = p.rig_patch(nominal, loads)
    assert nominal.sim is not None
    assert patch["sim.stage.resonance_hz"] == p.resonance_hz
    assert patch["sim.environment.k_e"] == pytest.approx(nominal.sim.environment.k_e * p.k_e_scale)
    assert patch["sim.force_sensor.noise_rms"] == pytest.approx(nominal.sim.force_sensor.noise_rms * p.noise_scale)
    assert patch["sim.load"]["kind"] == "constant" and patch["sim.load"]["mass_kg"] == 0.022


# ----------------------------------------------------------------------------- objective
def test_objective_is_the_worst_case_and_a_quantile_is_a_measured_value() -> None:
    runs = [_o(r) for r in (1.0, 2.0, 5.0, 3.0)]
    s = robust_score(runs, [], LIM)
    assert s.feasible and s.rmse_q_uN == 5.0 and s.max_q_uN == 15.0 and s.cost == pytest.approx(5.0 + 0.2 * 15.0)
    assert quantile([1.0, 2.0, 3.0, 4.0], 0.6) in (1.0, 2.0, 3.0, 4.0)


@pytest.mark.parametrize("bad, why", [(_o(1.0, fault="chatter", ran=0.5), "fault"), (_o(1.0, hf=2.5), "chatter"),
                                      (_o(1.0, drift=0.2), "unsettled")])
def test_constraints_are_hard_not_trade_offs(bad: Outcome, why: str) -> None:
    good = robust_score([_o(500.0)], [], LIM)        # poor accuracy, every constraint held
    broken = robust_score([_o(1.0), bad], [], LIM)    # far better accuracy, one constraint broken
    assert good.feasible and not broken.feasible and broken.cost > FAULT_COST > good.cost
    assert any(why in v for v in broken.violations)


def test_k_hat_is_checked_only_for_laws_with_an_adaptive_gain() -> None:
    lim = Limits(2.0, 0.05, False, 1.0, 0.2)
    assert robust_score([_o(1.0, drift=0.9)], [], lim).feasible


def test_margin_fault_is_a_violation_and_an_earlier_fault_costs_more() -> None:
    ok = robust_score([_o(1.0)], [_o(1.0)], LIM)
    late = robust_score([_o(1.0)], [_o(1.0, fault="chatter", ran=0.9)], LIM)
    early = robust_score([_o(1.0)], [_o(1.0, fault="chatter", ran=0.1)], LIM)
    assert ok.margin_ok and late.margin_ok is False and not late.feasible
    assert ok.cost < late.cost < early.cost


# ----------------------------------------------------------------------------- staircases, never worse
def test_paper_staircases_start_from_the_papers_values_both_ways_in_the_domains() -> None:
    stairs = paper_stairs("aretdic", ratio=1.5, count=6)
    keys = [s.param.key for s in stairs]
    assert keys[0] == M_TILDE.key and P.key in keys and ALPHA.key in keys
    m_up, m_down = stairs[0].ladders(1.05e-6)
    assert m_up[0] == pytest.approx(1.05e-6 * 1.5) and m_down[0] == pytest.approx(1.05e-6 / 1.5)
    rho = next(s for s in stairs if s.param is RHO)
    up, down = rho.ladders(0.4)
    assert all(0.0 < v < 1.0 for v in up + down) and up[0] > 0.4 > down[0]
    a_up, a_down = next(s for s in stairs if s.param is ALPHA).ladders(0.3)
    assert all(v >= 0.0 for v in a_up + a_down) and a_up[0] > 0.3 > a_down[0]


def test_never_worse_rule_can_fail() -> None:
    check_never_worse(before=10.0, after=10.0, accept_worse=False)
    check_never_worse(before=10.0, after=11.0, accept_worse=True)
    with pytest.raises(WorseThanStartError) as exc:
        check_never_worse(before=10.0, after=11.0, accept_worse=False)
    assert exc.value.exit_code != 0 and "--accept-worse" in str(exc.value)


def test_tune_that_ends_worse_writes_nothing_and_exits_non_zero(tmp_path: Path) -> None:
    """Note 4 from M/32 with a budget of 2 ends on its starting rung, far worse than the paper's gains."""
    out = tmp_path / "t.toml"
    args = ["tune", str(COSINE), "--note4", "--controller", "artdic", "--duration", "0.3", "--budget", "2",
            "--workers", "1", "--out", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 1, r.output
    assert "worse than the starting point" in r.output and not out.exists()
    r = CliRunner().invoke(app, [*args, "--accept-worse"])
    assert r.exit_code == 0, r.output and out.exists()


# ----------------------------------------------------------------------------- end to end
def test_cli_robust_tune_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "tuned.toml"
    r = CliRunner().invoke(app, ["tune", str(COSINE), "--controller", "aretdic_i", "--budget", "6",
                                 "--spec", str(small_spec(tmp_path)), "--workers", "1", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["candidates"] <= 6 and not d["worse"] and d["written"]
    assert d["tuning"]["tuned"]["cost"] <= d["tuning"]["paper"]["cost"]
    assert len(d["tuning"]["paper"]["outcomes"]) == 2 * 2 and len(d["held_out"]["tuned"]["outcomes"]) == 2 * 2
    assert len(d["tuning"]["tuned"]["margin"]) == 2            # M̃ × 1.5 on the nominal rig, both trajectories
    assert {p["name"] for p in d["plants"]}.isdisjoint({p["name"] for p in d["held_out_plants"]})
    assert d["before"]["gains.k3"] == 54.0                     # the staircases start from the paper's values
    assert all(math.isfinite(v) for v in d["tuning"]["tuned"]["k_hat_end_um_s2"])
    text = out.read_text()
    assert "puncture-rt tune" in text and "[gains]" in text
    r = CliRunner().invoke(app, ["config", "check", str(out)])
    assert r.exit_code == 0, r.output

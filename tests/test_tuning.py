"""``tune``: the parameter space and its constraints, the Note 4 staircases, CMA-ES, the patch, the CLI."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.apps.sweep.runner import Outcome
from puncture_rt.apps.tuning.cost import FAULT_COST, Score, run_cost, score
from puncture_rt.apps.tuning.space import B_D, K_D, M_D, P, RHO, Param, Patch, note2_ok, params_for
from puncture_rt.apps.tuning.staircase import Direction, Stair, note4_stairs, note4_start, walk

ROOT = Path(__file__).resolve().parents[1]
COSINE = ROOT / "configs" / "paper-cosine.toml"


def _o(rmse: float, hf: float = 0.0, fault: str | None = None, ran: float = 1.0) -> Outcome:
    return Outcome(0, "r", 0, "aretdic", rmse, 2 * rmse, 0.0, hf, fault, ran if fault else None, ran, 1.0, 0.0)


class FakeEvaluator:
    """Scores patches with a formula instead of a simulation."""

    def __init__(self, f: Callable[[Patch], Outcome]) -> None:
        self.f = f
        self.count = 0
        self.seen: list[Patch] = []

    def score(self, patches: Sequence[Patch]) -> list[Score]:
        self.count += len(patches)
        self.seen += patches
        return [score([self.f(p)]) for p in patches]


def test_cost_fault_dominates_and_worst_case_wins() -> None:
    assert run_cost(_o(10.0, hf=1.0), chatter_weight=10.0) == 20.0
    assert run_cost(_o(1.0, fault="force_limit", ran=0.5)) > run_cost(_o(1.0, fault="force_limit", ran=0.9)) > FAULT_COST
    s = score([_o(5.0), _o(9.0), _o(7.0)])
    assert s.cost == run_cost(_o(9.0)) and s.worst is not None and s.worst.force_rmse_uN == 9.0


@pytest.mark.parametrize("p", [RHO, P, B_D])
def test_unbounded_coordinates_keep_the_domain(p: Param) -> None:
    for y in (-50.0, -3.0, 0.0, 2.0, 50.0):
        v = p.from_unbounded(y)
        assert v > 0 and (v < 1 if p is RHO else True) and (v > 1 if p is P else True)
    assert p.from_unbounded(p.to_unbounded(0.4 if p is RHO else 1.3)) == pytest.approx(0.4 if p is RHO else 1.3)


def test_params_follow_each_controller() -> None:
    keys = {c: {p.key for p in params_for(c)} for c in ControllerName}
    assert "gains.c1" not in keys[ControllerName.TDIC] and "gains.alpha" not in keys[ControllerName.ARTDIC]
    assert "gains.alpha" in keys[ControllerName.ARETDIC] and "impedance.b_d" in keys[ControllerName.TDIC]


def test_note4_start_is_the_papers_step_2() -> None:
    start = note4_start("aretdic", {"gains.k_m": 3.5}, m_tilde0=1e-8)
    assert start["gains.c1"] == start["gains.c2"] == 1.0
    assert max(start["gains.k1"], start["gains.k2"], start["gains.k3"], start["gains.gamma"]) < 1e-6
    assert start["gains.alpha"] == 0.0 and start["gains.M_tilde"] == 1e-8 and start["gains.k_m"] == 3.5
    stairs = note4_stairs("aretdic", m_tilde0=1e-8, m_true=1e-6)
    order = [s.param.key.split(".")[1] for s in stairs]
    assert order == ["M_tilde", "c1", "c2", "rho", "k1", "k2", "k3", "k_m", "gamma", "mu", "k_d", "b_d", "m_d", "alpha"]
    m_ladder = stairs[0].rungs
    assert m_ladder[0] > 1e-8 and m_ladder[-1] <= 2e-6 * 1.0001 and all(b > a for a, b in zip(m_ladder, m_ladder[1:]))
    conservative = note4_stairs("aretdic", m_tilde0=1e-8, m_true=1e-6, conservative=True)
    assert len(conservative[0].rungs) > len(m_ladder)


def test_staircase_climbs_until_the_cost_degrades_then_stops() -> None:
    # cost falls with x until x = 8, rises after; the walk must stop one rung past 8
    ev = FakeEvaluator(lambda p: _o(abs(math.log2(p["x"]) - 3.0) + 1.0))
    stair = Stair("(2)", Param("x", "x"), Direction.UP, tuple(2.0 ** k for k in range(1, 12)))
    best, sc, trials = walk([stair], {"x": 1.0}, ev, budget=100, batch=1)
    assert best["x"] == 8.0 and sc.cost == 1.0
    assert max(p["x"] for p in ev.seen) == 16.0      # stopped at the first degraded rung


def test_staircase_keeps_a_margin_from_a_fault_edge() -> None:
    ev = FakeEvaluator(lambda p: _o(10.0 / p["x"]) if p["x"] < 10 else _o(1.0, fault="force_limit"))
    stair = Stair("(2)", Param("x", "x"), Direction.UP, tuple(2.0 ** k for k in range(1, 12)))
    best, _, _ = walk([stair], {"x": 1.0}, ev, budget=100, batch=3)
    assert best["x"] == 4.0                           # 8 is the last stable rung; one back


def test_both_ways_picks_the_better_direction_and_respects_note2() -> None:
    base = {M_D.key: 1.0, K_D.key: 100.0, B_D.key: 30.0}
    ev = FakeEvaluator(lambda p: _o(abs(p[K_D.key] - 40.0) + 1.0))
    stair = Stair("(6)", K_D, Direction.BOTH, ratio=1.5, count=6)
    best, _, _ = walk([stair], dict(base), ev, budget=100, batch=2, base=base)
    assert best[K_D.key] < 100.0
    assert all(note2_ok(p, base) for p in ev.seen)


def test_budget_is_never_exceeded() -> None:
    ev = FakeEvaluator(lambda p: _o(1.0 / p["x"]))
    stair = Stair("(2)", Param("x", "x"), Direction.UP, tuple(2.0 ** k for k in range(1, 40)))
    walk([stair], {"x": 1.0}, ev, budget=7, batch=3)
    assert ev.count == 7


def test_cma_keeps_the_constraints_and_never_returns_worse() -> None:
    pytest.importorskip("cma")
    from puncture_rt.apps.tuning.cmaes import cma_stage

    params = list(params_for("aretdic")) + [P]
    start = {**note4_start("aretdic", {"gains.k_m": 3.5, M_D.key: 0.0015, K_D.key: 500.0, B_D.key: 300.0},
                           m_tilde0=1e-7), P.key: 1.3}
    base = dict(start)

    def f(p: Patch) -> Outcome:
        assert 0 < p["gains.rho"] < 1 and p[P.key] > 1 and note2_ok(p, base)
        assert all(v > 0 for k, v in p.items() if k != "gains.alpha") and p["gains.alpha"] >= 0
        return _o(sum(math.log(v + 1e-3) ** 2 for v in p.values()))

    ev = FakeEvaluator(f)
    s0 = ev.score([start])[0]
    best, sc, gens = cma_stage(params, start, s0, ev, budget=60, base=base)
    assert gens >= 2 and sc.cost <= s0.cost and ev.count <= 60


def test_include_takes_a_gains_patch(tmp_path: Path) -> None:
    from puncture_rt.apps.tuning.patch import patch_text

    (tmp_path / "tuned.toml").write_text(patch_text({"gains.M_tilde": 4e-7, "impedance.k_d": 800.0}, ["test"]))
    run = tmp_path / "run.toml"
    run.write_text(f'include = ["{COSINE}", "tuned.toml"]\n[gains]\nk1 = 12.0\n')
    cfg = resolve(run)
    assert cfg.run.gains.M_tilde == 4e-7 and cfg.run.impedance.k_d == 800.0 and cfg.run.gains.k1 == 12.0
    assert cfg.run.gains.c1 == 1.6 and cfg.rig.name == "sim"   # the rest, and the rig, from paper-cosine
    r = CliRunner().invoke(app, ["config", "check", str(tmp_path / "tuned.toml"), str(run)])
    assert r.exit_code == 0, r.output
    (tmp_path / "loop.toml").write_text('include = ["loop.toml"]\n')
    r = CliRunner().invoke(app, ["config", "check", str(tmp_path / "loop.toml")])
    assert r.exit_code == 2 and "includes itself" in r.output


def test_cli_tune_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "tuned.toml"
    r = CliRunner().invoke(app, ["tune", str(COSINE), "--note4", "--controller", "artdic", "--duration", "0.3",
                                 "--budget", "8", "--workers", "1", "--out", str(out), "--json", "--accept-worse"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["candidates"] == 8 and d["after_score"]["cost"] <= d["stage1_score"]["cost"]
    text = out.read_text()
    assert "puncture-rt tune" in text and "[gains]" in text and "[impedance]" in text
    r = CliRunner().invoke(app, ["config", "check", str(out)])
    assert r.exit_code == 0, r.output


@pytest.mark.parametrize("args", [["--duration", "-1"], ["--rig", "/nonexistent.toml"], ["--budget", "1"]])
def test_cli_bad_input_is_exit_2(tmp_path: Path, args: list[str]) -> None:
    r = CliRunner().invoke(app, ["tune", str(COSINE), "--out", str(tmp_path / "t.toml"), *args])
    assert r.exit_code == 2, r.output
    assert not (tmp_path / "t.toml").exists()


def test_cli_refuses_to_overwrite_its_input(tmp_path: Path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text(COSINE.read_text().replace('rig = "../hal/sim.toml"', f'rig = "{ROOT / "hal" / "sim.toml"}"'))
    before = cfg.read_text()
    r = CliRunner().invoke(app, ["tune", str(cfg), "--duration", "0.1", "--budget", "2", "--workers", "1",
                                 "--out", str(cfg)])
    assert r.exit_code == 2 and cfg.read_text() == before


@pytest.mark.hardware
def test_hardware_tune_runs_through_run_and_stops_on_fault(tmp_path: Path) -> None:  # pragma: no cover
    """On an attached rig (PUNCTURE_RT_RIG = its rig file, PUNCTURE_RT_M = M from identify)."""
    rig = os.environ["PUNCTURE_RT_RIG"]
    r = CliRunner().invoke(app, ["tune", str(COSINE), "--note4", "--rig", rig, "--M", os.environ["PUNCTURE_RT_M"],
                                 "--duration", "1", "--budget", "6", "--out", str(tmp_path / "hw.toml"), "--json"])
    assert r.exit_code in (0, 4), r.output
    assert list((tmp_path / "hw-runs").glob("tune-*.mcap"))


def test_staircase_ends_on_a_plateau() -> None:
    ev = FakeEvaluator(lambda p: _o(5.0))
    stair = Stair("(4)", Param("x", "x"), Direction.UP, tuple(2.0 ** k for k in range(1, 20)))
    walk([stair], {"x": 1.0}, ev, budget=100, batch=1, patience=4)
    assert ev.count == 1 + 4

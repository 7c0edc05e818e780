"""Phase transfer (``transfer = "carry" | "bumpless"``): the controller pieces and the cell-puncture hold."""

from __future__ import annotations

from pathlib import Path

import pytest

from puncture_rt.config.controller import ControllerName, Gains, Impedance
from puncture_rt.config.loading import resolve
from puncture_rt.config.scenario import Scenario
from puncture_rt.blocks.controllers import make_controller
from puncture_rt.run.clocks.lockstep import simulate
from puncture_rt.blocks.references.sequence import PhaseSequence

ROOT = Path(__file__).resolve().parent.parent
PUNCTURE = Impedance(m_d=0.0018, b_d=240.0, k_d=106.0, k_f=10000.0)
HOLD = Impedance(m_d=0.0018, b_d=240.0, k_d=106.0, k_f=0.0)


def _drive(ctl, n: int = 200) -> None:  # type: ignore[no-untyped-def]
    """Steps with a persistent force error, so the manifold integral builds up."""
    for k in range(n):
        ctl.step(0.01 * k, 300.0, 0.0, 0.0, 0.0, 500.0)


@pytest.mark.parametrize("name", list(ControllerName))
@pytest.mark.parametrize("bumpless", [False, True])
def test_set_impedance_carries_or_restarts_the_manifold_integral(name: ControllerName, bumpless: bool) -> None:
    ctl = make_controller(name, Gains(), PUNCTURE)
    _drive(ctl)
    before = ctl.manifold.integral  # type: ignore[attr-defined]
    k_hat, H_hat = ctl.gain.k_hat, ctl.tde.H_hat
    assert abs(before) > 1.0
    ctl.set_impedance(HOLD, bumpless=bumpless)
    assert ctl.impedance == HOLD
    assert ctl.manifold.integral == (0.0 if bumpless else before)  # type: ignore[attr-defined]
    # the plant's estimates are not the objective's: they carry over either way
    assert (ctl.gain.k_hat, ctl.tde.H_hat) == (k_hat, H_hat)


@pytest.mark.parametrize("name", [ControllerName.ARTDIC, ControllerName.ARETDIC_I, ControllerName.ARETDIC])
def test_bumpless_first_s_is_the_manifold_variable_plus_one_step(name: ControllerName) -> None:
    """After a bumpless transfer, s = v + c1·Δt·(v + c2·sig(v)^ρ): the integral starts from zero."""
    g = Gains()
    ctl = make_controller(name, g, PUNCTURE)
    _drive(ctl)
    ctl.set_impedance(HOLD, bumpless=True)
    out = ctl.step(2.0, 120.0, 2.0, 0.0, 0.0, 0.0)
    v = out.sigma
    inner = v + g.c2 * (abs(v) ** g.rho) * (1.0 if v > 0 else -1.0)
    assert out.s == pytest.approx(v + g.c1 * g.dt_s * inner, rel=1e-12, abs=1e-12)


def test_transfer_is_inherited_from_the_scenario_and_a_phase_wins() -> None:
    sc = Scenario.model_validate({"transfer": "bumpless", "phases": [
        {"name": "a", "duration_s": 1.0}, {"name": "b", "duration_s": 1.0, "transfer": "carry"},
        {"name": "c", "duration_s": 1.0}]})
    assert [p.bumpless for p in PhaseSequence(sc, PUNCTURE).phases] == [True, False, True]
    plain = Scenario.model_validate({"phases": [{"name": "a", "duration_s": 1.0}]})
    assert plain.transfer == "carry"  # the paper's behaviour unless asked
    assert not PhaseSequence(plain, PUNCTURE).phases[0].bumpless
    with pytest.raises(ValueError):
        Scenario.model_validate({"transfer": "smooth", "phases": [{"name": "a", "duration_s": 1.0}]})


@pytest.mark.parametrize("transfer", ["bumpless", "carry"])
def test_cell_puncture_injection_hold(transfer: str) -> None:
    """Issue 8 target: injection-hold position RMSE ≤ 1 µm and MAX ≤ 2 µm with the transfer on.

    With ``carry`` (the paper as printed) the integral built up under force control drifts
    the hold by tens of µm; that case is kept so the test can tell the two apart.
    """
    cfg = resolve(ROOT / "configs" / "cell-puncture.toml", overrides=[f'scenario.transfer="{transfer}"'])
    res = simulate(cfg, controller=ControllerName.ARETDIC, duration_s=2.9)  # past the end of the hold (~1.34 s + 1.5 s)
    assert res.summary["fault"] is None
    hold = res.summary["phases"]["injection"]["position"]
    if transfer == "bumpless":
        assert hold["rmse_um"] <= 1.0 and hold["max_um"] <= 2.0
    else:
        assert hold["rmse_um"] > 10.0
    assert res.summary["phases"]["penetration"]["force"]["rmse_uN"] < 10.0

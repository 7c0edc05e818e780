"""Live gain changes (service/gains.py): validated by the config schema, applied in the law's containers, bumpless k3."""

from __future__ import annotations

import pytest

from puncture_rt.blocks.controllers.laws import make_controller
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.core.errors import UsageError
from puncture_rt.service.gains import apply_gain, plan_gain_change

Z_LAWS = [ControllerName.ARTDIC, ControllerName.ARETDIC_I, ControllerName.ARETDIC, ControllerName.ARETDIC_NOZDOT]


@pytest.fixture(scope="module")
def cfg():
    return resolve("configs/paper-cosine.toml")


@pytest.mark.parametrize("law", Z_LAWS)
def test_a_valid_change_has_old_and_new(cfg, law: ControllerName) -> None:
    ch = plan_gain_change(cfg.run, law, "gains.k1=20")
    assert (ch.key, ch.old, ch.new) == ("gains.k1", cfg.run.gains.k1, 20.0)
    again = plan_gain_change(cfg.run, law, "gains.k1=25", current={"k1": 20.0})
    assert again.old == 20.0  # the live value, not the file's


@pytest.mark.parametrize(("assignment", "why"), [
    ("gains.k1=-3", "greater than 0"),        # the schema's bound
    ("gains.k1=1e12", "less than or equal"),
    ("gains.k1=abc", "takes a number"),
    ("gains.c1=2", "live changes take"),        # not a live gain
    ("impedance.k_d=10", "gains.<name>=<value>"),
    ("gains.k1", "gains.<name>=<value>"),
])
def test_refused_with_the_reason(cfg, assignment: str, why: str) -> None:
    with pytest.raises(UsageError, match=why):
        plan_gain_change(cfg.run, ControllerName.ARTDIC, assignment)


def test_tdic_has_no_reaching_law(cfg) -> None:
    with pytest.raises(UsageError, match="no reaching law"):
        plan_gain_change(cfg.run, ControllerName.TDIC, "gains.k1=20")
    ctl = make_controller(ControllerName.TDIC, cfg.run.gains, cfg.run.impedance)
    assert apply_gain(ctl, 0, 20.0) is False


@pytest.mark.parametrize("law", Z_LAWS)
def test_apply_writes_the_laws_parameters_and_k3_is_bumpless(cfg, law: ControllerName) -> None:
    ctl = make_controller(law, cfg.run.gains, cfg.run.impedance)
    reach = ctl.reach  # type: ignore[attr-defined]
    assert apply_gain(ctl, 0, 20.0) and reach.k1 == 20.0
    assert apply_gain(ctl, 1, 3.0) and reach.k2 == 3.0
    reach.sign_integral = 0.01  # ∫sign(s) dt built up, s
    term = reach.half_k3 * reach.sign_integral
    assert apply_gain(ctl, 2, 108.0) and reach.half_k3 == 54.0
    assert reach.half_k3 * reach.sign_integral == pytest.approx(term)  # (k3/2)·∫ continuous
    assert apply_gain(ctl, 7, 1.0) is False

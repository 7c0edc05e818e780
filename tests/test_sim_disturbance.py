"""The stage disturbances of ``[sim.disturbance]`` (issue 19): force, gain drift, friction; off by default."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from puncture_rt.apps.reproduction.jobs import DISTURBANCE_RIGS, Job, JobResult
from puncture_rt.apps.reproduction.report import disturbance_rows
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.sim import AmplifierDynamics, BoucWen, Disturbance, Membrane, SimPhysics
from puncture_rt.hal.sim import Plant
from puncture_rt.hal.sim.slots import P_DIST_ON

ROOT = Path(__file__).resolve().parents[1]
DT_S = 1e-4
SUB = 4


def _plant(dist: Disturbance, **kw: object) -> Plant:
    """Linear stage (ideal amplifier, no hysteresis, no contact) with ``dist``; amplifier gain 1."""
    args: dict[str, object] = dict(hysteresis=BoucWen(enabled=False), amplifier=AmplifierDynamics(enabled=False),
                                   environment=Membrane(x_e_um=1e9), disturbance=dist)
    args.update(kw)
    return Plant(SimPhysics(**args), out_min_V=-20.0, out_max_V=150.0, gain=1.0,  # type: ignore[arg-type]
                 dt_s=DT_S / SUB)


def _run(p: Plant, u_V: float, t_s: float) -> np.ndarray:
    """Hold ``u_V`` for ``t_s``; x at every control period, µm."""
    p.set_amp_input(u_V)
    xs = np.empty(int(round(t_s / DT_S)))
    for i in range(len(xs)):
        p.step(SUB)
        xs[i] = p.x_um
    return xs


def test_default_is_off_and_every_rig_but_the_disturbance_rigs_keeps_it_off() -> None:
    assert not Disturbance().active
    assert _plant(Disturbance()).params[P_DIST_ON] == 0.0
    for path in sorted((ROOT / "hal").glob("sim*.toml")):
        with path.open("rb") as fh:
            sim = RigConfig.model_validate(tomllib.load(fh)).sim
        assert sim is not None
        assert sim.disturbance.active == path.name.startswith("sim-dist-"), path.name


def test_all_zero_terms_compute_the_plant_without_them() -> None:
    # active with zero terms (a bias of 0 is not "off", a drift of 0 is g = 1): same bits as off
    on = _plant(Disturbance(force_freq_hz=3.0))
    on.params[P_DIST_ON] = 1.0
    a, b = _run(on, 30.0, 0.05), _run(_plant(Disturbance()), 30.0, 0.05)
    assert np.array_equal(a, b)


def test_force_bias_moves_the_free_stage_by_bias_over_k() -> None:
    p = _plant(Disturbance(force_bias_uN=2.0e4))
    k = SimPhysics().stage.k_uN_per_um
    x = _run(p, 0.0, 1.0)  # ζ = 0.05 at 100 Hz: settled well within 1 s
    assert x[-1] == pytest.approx(2.0e4 / k, rel=1e-3)


def test_sinusoidal_force_gives_the_stage_response_amplitude() -> None:
    f_hz, amp = 8.0, 5.0e3
    p = _plant(Disturbance(force_amplitude_uN=amp, force_freq_hz=f_hz))
    st = SimPhysics().stage
    w = 2 * math.pi * f_hz
    want = amp / abs(st.k_uN_per_um - st.mass_kg * w * w + 1j * st.b_uN_s_per_um * w)
    x = _run(p, 0.0, 2.0)[10000:]  # the last second: the transient has decayed
    assert (x.max() - x.min()) / 2 == pytest.approx(want, rel=0.01)


def test_gain_drift_scales_the_static_gain_with_its_time_constant() -> None:
    p = _plant(Disturbance(gain_drift_frac=0.05, gain_drift_tau_s=0.5))
    x = _run(p, 30.0, 5.0)  # G = 1 µm/V, 30 V: 30 µm cold, 31.5 µm warm
    assert x[-1] == pytest.approx(30.0 * 1.05, rel=1e-4)
    assert x[int(0.5 / DT_S) - 1] == pytest.approx(30.0 * (1 + 0.05 * (1 - math.exp(-1.0))), rel=2e-3)
    assert p.M_true() == pytest.approx(SimPhysics().stage.M_true() / 1.05, rel=1e-4)


def test_friction_takes_energy_out_of_a_free_oscillation() -> None:
    def ring(fric_uN: float) -> float:
        p = _plant(Disturbance(coulomb_friction_uN=fric_uN))
        _run(p, 50.0, 1.0)
        return float(np.ptp(_run(p, 0.0, 0.2)[1000:]))  # released: ringing after 0.1 s

    free, rubbing = ring(0.0), ring(5.0e3)
    assert rubbing < 0.5 * free
    # Coulomb friction decays the amplitude linearly, by 4·f_c/k a cycle (a damped line, not zero)
    assert rubbing > 0.0


def _result(c: str, dist: str, rmse: float, chatter: float, scale: float = 1.0) -> JobResult:
    job = Job("disturbances", "configs/paper-cosine.toml", c, "default", 0, (("disturbance", dist), ("scale", scale)),
              rig_file=DISTURBANCE_RIGS[dist])
    return JobResult(job=job, fault=None, overall={"force": {"rmse_uN": rmse, "max_uN": 3 * rmse}}, phases={},
                     extra={"chatter_V": chatter})


def test_disturbance_rows_give_each_law_its_own_ratio() -> None:
    res = [_result("aretdic", "none", 10.0, 1.0), _result("aretdic", "stage force", 20.0, 3.0),
           _result("aretdic_i", "none", 5.0, 0.5), _result("aretdic_i", "stage force", 5.5, 0.5),
           _result("aretdic", "stage force", 40.0, 3.0, scale=10.0)]
    rows_10 = [r for r in disturbance_rows(res) if r["scale"] == 10.0]
    assert [r["rmse_ratio"] for r in rows_10] == [pytest.approx(4.0)]  # against the unscaled undisturbed run
    rows = {(r["controller"], r["disturbance"]): r for r in disturbance_rows(res) if r["scale"] == 1.0}
    assert rows[("aretdic", "stage force")]["rmse_ratio"] == pytest.approx(2.0)
    assert rows[("aretdic", "stage force")]["chatter_ratio"] == pytest.approx(3.0)
    assert rows[("aretdic_i", "stage force")]["rmse_ratio"] == pytest.approx(1.1)
    assert rows[("aretdic_i", "none")]["max_ratio"] == pytest.approx(1.0)
    assert rows[("aretdic", "stage force")]["rig_file"] == "hal/sim-dist-force.toml"

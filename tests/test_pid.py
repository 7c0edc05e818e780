"""The PID law (blocks/controllers/pid.py): eqs. P1–P5 against an independent transcription, its lifecycle, its runs."""

from __future__ import annotations

import math
import random
from pathlib import Path

import numpy as np
import pytest

from puncture_rt.blocks.controllers import make_controller
from puncture_rt.blocks.controllers.pid import PID, PidGains
from puncture_rt.config.controller import Gains, Impedance
from puncture_rt.config.loading import resolve
from puncture_rt.core.errors import ConfigError
from puncture_rt.run.clocks.lockstep import simulate

DT = 1e-4
G = PidGains(kp_V_per_um=0.2, ki_V_per_um_s=40.0, kd_V_s_per_um=0.001, d_cutoff_hz=300.0,
             force_weight_um_per_uN=0.01, tracking_s=0.002)


def _transcription(inputs: list[tuple[float, ...]], applied: list[float], u0: float) -> list[tuple[float, ...]]:
    """P1–P5 written out again, straight from the module docstring."""
    a = math.exp(-2.0 * math.pi * G.d_cutoff_hz * DT)
    ui, d, e_prev, out = u0, 0.0, None, []
    u_last = u0
    for (x, f, xd, _v, _a, fd), ua in zip(inputs, applied, strict=True):
        e = (x - xd) + G.force_weight_um_per_uN * (f - fd)
        if e_prev is None:
            e_prev = e
        d = a * d + (1.0 - a) * (e - e_prev) / DT
        u = ui - G.kp_V_per_um * e - G.kd_V_s_per_um * d
        out.append((u, e, d, -G.kp_V_per_um * e, ui, -G.kd_V_s_per_um * d))
        e_prev = e
        ui = ui - G.ki_V_per_um_s * e * DT
        u_last = u
        ui += DT / G.tracking_s * (ua - u_last)
    return out


def test_step_matches_the_transcription_with_limits() -> None:
    rnd = random.Random(5)
    inputs = [(rnd.uniform(0, 50), rnd.uniform(0, 500), rnd.uniform(0, 60), 0.0, 0.0, rnd.uniform(0, 500))
              for _ in range(300)]
    ctl = make_controller("pid", Gains(), Impedance(), G)
    assert isinstance(ctl, PID)
    ctl.on_activate(2.0)
    got, applied = [], []
    for inp in inputs:
        o = ctl.step(*inp)
        got.append((o.u_V, o.s, o.sigma, o.k_hat, o.H_hat, o.Xi))
        ua = min(max(o.u_V, -5.0), 5.0)  # a supervisor's limit: P5 pulls the integral back
        applied.append(ua)
        ctl.applied(ua)
    want = _transcription(inputs, applied, 2.0)
    assert any(abs(u[0]) > 5.0 for u in want)  # the limits did act
    np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-12, atol=1e-12)


def test_start_is_bumpless_and_the_derivative_has_no_kick() -> None:
    ctl = make_controller("pid", Gains(), Impedance(), G)
    ctl.on_activate(3.25)
    o = ctl.step(40.0, 0.0, 40.0, 0.0, 0.0, 0.0)       # on target: u is the voltage applied at START
    assert o.u_V == 3.25 and o.Xi == 0.0
    ctl.applied(o.u_V)
    o = ctl.step(41.0, 0.0, 40.0, 0.0, 0.0, 0.0)
    assert o.Xi != 0.0                                  # a real error change does reach the D term


def test_gap_reprimes_the_derivative_and_keeps_the_integral() -> None:
    ctl = make_controller("pid", Gains(), Impedance(), G)
    ctl.on_activate(0.0)
    for _ in range(50):
        ctl.applied(ctl.step(45.0, 0.0, 40.0, 0.0, 0.0, 0.0).u_V)
    ui = ctl.out.H_hat
    ctl.on_gap(3)
    o = ctl.step(60.0, 0.0, 40.0, 0.0, 0.0, 0.0)        # a jump across the gap
    assert o.sigma == 0.0 and o.Xi == 0.0               # no derivative of the gap
    assert o.H_hat == pytest.approx(ui - G.ki_V_per_um_s * 5.0 * DT)


def test_impedance_changes_leave_the_law_alone() -> None:
    ctl = make_controller("pid", Gains(), Impedance(), G)
    before = list(ctl.params)
    ctl.set_impedance(Impedance(m_d=0.0018, b_d=240.0, k_d=106.0, k_f=1.0), bumpless=True)
    assert list(ctl.params) == before


def test_run_file_table_sets_the_gains_and_bad_keys_name_the_field() -> None:
    cfg = resolve(None, overrides=['controller="pid"', "controllers.pid.kp_V_per_um=0.05"])
    p = cfg.run.law_params()
    assert isinstance(p, PidGains) and p.kp_V_per_um == 0.05 and p.ki_V_per_um_s == PidGains().ki_V_per_um_s
    with pytest.raises(ConfigError, match=r"controllers\.pid\.kp_gain: unknown key"):
        resolve(None, overrides=["controllers.pid.kp_gain=1.0"])
    with pytest.raises(ConfigError, match=r"controllers\.pid\.ki_V_per_um_s: .*greater than or equal to 0"):
        resolve(None, overrides=["controllers.pid.ki_V_per_um_s=-1.0"])
    with pytest.raises(ConfigError, match=r"controllers\.aretdic: this law has no table of its own"):
        resolve(None, overrides=["controllers.aretdic.c1=1.0"])


def test_pid_tracks_the_cosine_in_simulate() -> None:
    res = simulate(resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false"]), controller="pid",
                   duration_s=2.0)
    assert res.summary.final_state == "finished", res.summary.fault
    run = res.samples[res.samples["state"] == 2]
    assert len(run) == 20000
    # the recorded slots hold the law's signals: s = e, h_hat = u_I, and u = P + I + D
    np.testing.assert_allclose(run["s"], run["x_um"] - run["x_ref_um"], atol=1e-9)
    np.testing.assert_allclose(run["u_raw_v"], run["k_hat"] + run["h_hat"] + run["xi"], rtol=1e-12, atol=1e-12)
    assert float(np.sqrt(np.mean(run["s"][5000:] ** 2))) < 10.0  # it tracks (a 100 µm peak-to-peak cosine)


def test_pid_runs_in_run(tmp_path: Path, tolerant_rig: Path) -> None:
    from puncture_rt.recording.reader import read_recording
    from puncture_rt.service.realtime import run

    out = tmp_path / "pid.mcap"
    from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES

    # watchdogs opened wide: this shared host stalls (test_fixed_rate does the same)
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig,
                  overrides=["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES])
    summary = run(cfg, controller="pid", duration_s=0.5, out_path=out, rt=False)
    assert summary.controller == "pid" and summary.final_state == "finished", summary.fault
    rec = read_recording(out)
    s = rec.samples[rec.samples["state"] == 2]
    np.testing.assert_allclose(s["u_raw_v"], s["k_hat"] + s["h_hat"] + s["xi"], rtol=1e-12, atol=1e-12)

"""Eqs. 5–7 against hand-derived values, and the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.analysis.steady_state import steady_state
from puncture_rt.cli.main import app
from puncture_rt.config.controller import Environment, Impedance


def test_hand_values_step_kf() -> None:
    # k_e = 0.5, n = 1.5, f_d = 500: (f_d/k_e)^(1/3) = 10, k̄_e = 1.5·0.5·10 = 7.5
    env = Environment(k_e=0.5, n=1.5)
    r = steady_state(Impedance(k_f=10000.0), env, f_d_uN=500.0, x_d_um=60.0)
    bracket = 1.5 * 500.0 + 7.5 * (0.0 - 60.0)          # 300
    assert r.k_bar_e_uN_per_um == pytest.approx(7.5)
    assert r.e_ps_um == pytest.approx(10000.0 / (500.0 + 75000.0) * bracket)
    assert r.e_fs_uN == pytest.approx(-500.0 / (500.0 + 75000.0) * bracket)
    assert r.x_d_zero_force_error_um == pytest.approx(100.0)  # eq. 7: δ_c = (f_d/k_e)^(1/n)
    r1 = steady_state(Impedance(k_f=1.0), env, f_d_uN=500.0, x_d_um=60.0)
    assert r1.f_ss_uN == pytest.approx(500.0 - 500.0 / 507.5 * 300.0)
    # e_fs = −(k_d/k_f)·e_ps (eq. 6)
    assert r.e_fs_uN == pytest.approx(-500.0 / 10000.0 * r.e_ps_um)


def test_zero_force_error_at_eq7_xd() -> None:
    env = Environment(k_e=1.4, n=1.5, x_e_um=3.0)
    x0 = steady_state(Impedance(), env, f_d_uN=300.0, x_d_um=0.0).x_d_zero_force_error_um
    r = steady_state(Impedance(), env, f_d_uN=300.0, x_d_um=x0)
    assert abs(r.e_fs_uN) < 1e-9 and abs(r.e_ps_um) < 1e-9


def test_linearization_is_tangent() -> None:
    env = Environment(k_e=0.5, n=1.5)
    r = steady_state(Impedance(), env, f_d_uN=500.0, x_d_um=60.0)
    h = 1e-4
    delta = (500.0 / 0.5) ** (1 / 1.5)
    slope = (0.5 * (delta + h) ** 1.5 - 0.5 * (delta - h) ** 1.5) / (2 * h)
    assert r.k_bar_e_uN_per_um == pytest.approx(slope, rel=1e-6)
    assert math.isfinite(r.x_ss_um)


def test_cli_steady_state(root: Path) -> None:
    res = CliRunner().invoke(app, ["analyze", "steady-state", str(root / "configs" / "paper-step-kf.toml"), "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert d["k_bar_e_uN_per_um"] == pytest.approx(7.5)
    res = CliRunner().invoke(app, ["analyze", "steady-state", str(root / "configs" / "paper-cosine.toml")])
    assert res.exit_code == 2  # cosine references: needs --f-d/--x-d
    assert "--f-d" in res.output

"""Controllers and their building blocks, against values derived by hand from the equations."""

from __future__ import annotations

import math
import random
import statistics

import pytest
import numpy as np

from _plants import linear_plant_run
from puncture_rt.analysis.steady_state import steady_state
from puncture_rt.config.controller import (Adaptation, ControllerName, DerivativeFilter, Environment, FilterKind,
                                           Gains, Impedance)
from puncture_rt.blocks.controllers import make_controller
from puncture_rt.blocks.controllers.adaptive import ADAPT_LEAKAGE, ADAPT_PAPER, ADAPT_PROJECTION, AdaptiveGain
from puncture_rt.blocks.controllers.filters import Differentiator, LowPass
from puncture_rt.blocks.controllers.impedance import ImpedanceFilter
from puncture_rt.blocks.controllers.manifolds import ImpedanceManifold, ItsmManifold, sig, sign
from puncture_rt.blocks.controllers.reaching import SuperTwistingReachingLaw
from puncture_rt.blocks.controllers.tde import TimeDelayEstimator

NONE = DerivativeFilter(kind=FilterKind.NONE)
RAW = Gains(accel_filter=NONE, velocity_filter=NONE, adaptation=Adaptation.PAPER)  # the transcription is eq. 27 verbatim
DT = 1e-4
ALL = list(ControllerName)


# --- building blocks -------------------------------------------------------------------
def test_sig_and_sign() -> None:
    assert sig(4.0, 0.5) == 2.0
    assert sig(-4.0, 0.5) == -2.0
    assert sig(0.0, 0.4) == 0.0
    assert sig(-8.0, 1.0 / 3.0) == pytest.approx(-2.0)
    assert (sign(3.0), sign(-0.1), sign(0.0)) == (1.0, -1.0, 0.0)


def test_lowpass_exact_first_order_step() -> None:
    lp = LowPass(DerivativeFilter(kind=FilterKind.LOWPASS1, cutoff_hz=100.0), DT)
    lp.reset(0.0)
    a = math.exp(-2 * math.pi * 100.0 * DT)
    y = [lp(1.0) for _ in range(3)]
    assert y == pytest.approx([1 - a, 1 - a**2, 1 - a**3], rel=1e-12)
    lp2 = LowPass(DerivativeFilter(kind=FilterKind.LOWPASS2, cutoff_hz=100.0), DT)
    lp2.reset(0.0)
    y1 = lp2(1.0)
    assert y1 == pytest.approx((1 - a) * (1 - a), rel=1e-12)  # second section sees (1−a)


def test_differentiator_on_parabola() -> None:
    # x = t² → ẋ_k (backward) = (2k − 1)Δt, ẍ central = 2 exactly
    d = Differentiator(DT, velocity=NONE, accel=NONE)
    d.update(0.0)
    d.update(DT**2)
    for k in range(2, 6):
        v, a = d.update((k * DT) ** 2)
        assert v == pytest.approx((2 * k - 1) * DT, rel=1e-9)
        assert a == pytest.approx(2.0, rel=1e-6)


def test_impedance_roots_paper_values() -> None:
    ups, om = Impedance().roots()
    assert ups + om == pytest.approx(300 / 0.0015, rel=1e-12)   # Υ + Ω = B_d (eq. 11)
    assert ups * om == pytest.approx(500 / 0.0015, rel=1e-12)   # ΥΩ = K_d
    assert ups == pytest.approx(1.66668, rel=1e-5)             # docs/reading-decisions.md §2
    assert om == pytest.approx(199998.3, rel=1e-6)


def test_force_filter_exact_zoh_step() -> None:
    imp = Impedance(m_d=1.0, b_d=30.0, k_d=200.0, k_f=50.0)  # Υ = 10, Ω = 20
    zf = ImpedanceFilter(imp, DT)
    assert (zf.upsilon, zf.omega) == pytest.approx((10.0, 20.0))
    zf.update(0.0, 0.0, 0.0)
    a = math.exp(-20.0 * DT)
    K_f = 50.0
    z1 = zf.update(1.0, 2.0, 3.0)
    e_fl = (1 - a) * K_f / 20.0 * 3.0
    assert zf.e_fl == pytest.approx(e_fl, rel=1e-12)
    assert zf.e_fl_dot == pytest.approx(K_f * 3.0 - 20.0 * e_fl, rel=1e-12)  # eq. 10
    assert z1 == pytest.approx(2.0 + 10.0 * 1.0 + e_fl, rel=1e-12)          # eq. 9
    zf.update(1.0, 2.0, 3.0)
    assert zf.z_dot_prev == pytest.approx((z1 - 0.0) / DT, rel=1e-12)
    assert zf.e_fl == pytest.approx(a * e_fl + (1 - a) * K_f / 20.0 * 3.0, rel=1e-12)


@pytest.mark.parametrize("imp,dt", [(Impedance(m_d=1.0, b_d=30.0, k_d=200.0, k_f=50.0), 1e-5),
                                    (Impedance(), 1e-7)])
def test_eq12_xi_over_md_equals_zdot_plus_omega_z(imp: Impedance, dt: float) -> None:
    """ξ/m_d = ż + Ω·z (eq. 12) for smooth e_p(t), e_f(t), with z from the discrete filter."""
    w1, w2 = 7.0, 11.0
    zf = ImpedanceFilter(imp, dt)
    ups, om = imp.roots()
    K_f = imp.k_f / imp.m_d
    # start e_fl on its forced response so no initial transient remains
    n = 20000
    zs = []
    for i in range(n):
        t = i * dt
        e_p, e_pd = math.sin(w1 * t), w1 * math.cos(w1 * t)
        e_f = math.cos(w2 * t)
        zs.append(zf.update(e_p, e_pd, e_f))
    # compare at the end (transients of e_fl decay as e^{−Ωt})
    i = n - 2
    t = i * dt
    zdot = (zs[i + 1] - zs[i - 1]) / (2 * dt)
    e_p, e_pd, e_pdd = math.sin(w1 * t), w1 * math.cos(w1 * t), -w1 * w1 * math.sin(w1 * t)
    e_f = math.cos(w2 * t)
    xi_over_md = e_pdd + imp.b_d / imp.m_d * e_pd + imp.k_d / imp.m_d * e_p + K_f * e_f
    assert zdot + om * zs[i] == pytest.approx(xi_over_md, rel=2e-3, abs=2e-3 * abs(K_f))


def test_itsm_manifold_two_steps() -> None:
    m = ItsmManifold(c1=1.6, c2=1.7, rho=0.4, dt_s=DT)
    s1 = m.update(2.0)
    inner1 = 2.0 + 1.7 * 2.0**0.4
    assert s1 == pytest.approx(2.0 + 1.6 * inner1 * DT, rel=1e-12)
    assert m.drive == pytest.approx(1.6 * inner1, rel=1e-12)
    s2 = m.update(-1.0)
    inner2 = -1.0 - 1.7
    assert s2 == pytest.approx(-1.0 + 1.6 * (inner1 + inner2) * DT, rel=1e-12)


def test_impedance_manifold_tdic() -> None:
    m = ImpedanceManifold(m_d=0.5, b_d=3.0, k_d=4.0, k_f=2.0, dt_s=DT)
    s = m.update(1.0, 2.0, -1.0)
    d = (3.0 * 2.0 + 4.0 * 1.0 + 2.0 * -1.0) / 0.5
    assert m.drive == pytest.approx(d)
    assert s == pytest.approx(2.0 + d * DT)


def test_super_twisting_reaching_law() -> None:
    r = SuperTwistingReachingLaw(k1=30.0, k2=2.6, k3=54.0, p=1.3, dt_s=DT)
    v1 = r.update(4.0)
    assert v1 == pytest.approx(-30 * 2.0 - 2.6 * 4.0**1.3 - 27.0 * DT, rel=1e-12)
    v2 = r.update(-1.0)
    assert v2 == pytest.approx(30.0 + 2.6 - 27.0 * 0.0, rel=1e-12)  # ∫sign = DT − DT = 0


def test_adaptive_gain_eq27() -> None:
    g = AdaptiveGain(gamma=0.06, mu=0.005, k_m=3.5, k0=3.5, dt_s=DT)
    assert g.update(0.01) == pytest.approx(3.5 + 0.06 * DT * 2.0)         # |s| > μ: grows
    k = g.k_hat
    assert g.update(0.0025) == pytest.approx(k - 0.06 * DT * 0.5)         # |s| < μ, k̂ > k_m: shrinks
    for _ in range(100):
        g.update(0.0025)
    assert g.k_hat == 3.5                                                 # never below the floor k_m
    assert g.update(0.001) == 3.5                                         # frozen at k_m


@pytest.mark.parametrize("mode", [ADAPT_PAPER, ADAPT_PROJECTION, ADAPT_LEAKAGE])
def test_adaptive_gain_modes_under_a_persistent_s(mode: int) -> None:
    """|s| never below μ (what the rigs show, docs/session.md): eq. 27 grows without bound, the others do not."""
    g = AdaptiveGain(gamma=0.06, mu=0.005, k_m=3.5, k0=3.5, dt_s=DT, mode=mode, k_max=100.0, leak_per_s=2.0)
    ks = [g.update(1.0) for _ in range(200_000)]  # 20 s at |s| = 1 = 200·μ: rate γ·200 = 12 µm/s³
    if mode == ADAPT_PAPER:
        assert ks[-1] == pytest.approx(3.5 + 12.0 * 20.0, rel=1e-6)  # linear growth, never stops
    elif mode == ADAPT_PROJECTION:
        assert max(ks) == 100.0 and ks[-1] == 100.0                    # held at k_max
    else:
        # σ-modification: dk̂/dt = 12 − 2·(k̂ − k_m) settles at k_m + 6
        assert ks[-1] == pytest.approx(3.5 + 6.0, rel=1e-3) and max(ks) <= 3.5 + 6.0 + 1e-9


def test_adaptive_gain_paper_mode_is_eq27_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    a = AdaptiveGain(gamma=0.06, mu=0.005, k_m=3.5, k0=3.5, dt_s=DT)
    b = AdaptiveGain(gamma=0.06, mu=0.005, k_m=3.5, k0=3.5, dt_s=DT, mode=ADAPT_PROJECTION, k_max=1e300)
    for s in rng.normal(0.0, 0.01, 5000):
        assert a.update(float(s)) == b.update(float(s))


def test_tde_plain_and_enhanced() -> None:
    tde = TimeDelayEstimator(2.0, 0.3, accel_filter=NONE, dt_s=DT)
    tde.applied(4.0)
    c1 = tde.update(10.0)
    assert tde.H_hat == pytest.approx(10.0 - 4.0 / 2.0)           # eq. 16
    assert c1 == pytest.approx(8.0 + 0.3 * 8.0)                   # Ĥ + αΞ with Ĥ(t−2Δt) = 0
    tde.applied(2.0)
    c2 = tde.update(5.0)
    assert tde.Xi == pytest.approx((5.0 - 1.0) - 8.0)             # eq. 23
    assert c2 == pytest.approx(4.0 + 0.3 * (4.0 - 8.0))           # eq. 24


# --- composition: an independent transcription of eqs. 24/26, 29, 30, 31 ---------------
def _reference_u_series(name: ControllerName, g: Gains, imp: Impedance, inputs: list[tuple[float, ...]],
                        applied: list[float]) -> list[float]:
    ups, om = imp.roots()
    Kf = imp.k_f / imp.m_d
    a = math.exp(-om * g.dt_s)
    dt = g.dt_s
    alpha = g.alpha if name in (ControllerName.ARETDIC, ControllerName.ARETDIC_I, ControllerName.ARETDIC_NOZDOT) else 0.0
    xs: list[float] = []
    e_fl = None
    zs: list[float] = []
    H_prev = 0.0
    I = 0.0
    W = 0.0
    k_hat = g.k_m
    u_prev = 0.0
    us = []
    for k, (x, f, xd, xdd, xddd, fd) in enumerate(inputs):
        xs.append(x)
        x1 = xs[-2] if k >= 1 else x
        x2 = xs[-3] if k >= 2 else x1
        v = (x - x1) / dt
        acc = (x - 2 * x1 + x2) / dt**2
        e_p, e_f, e_pd = x - xd, f - fd, v - xdd
        H = acc - u_prev / g.M_tilde
        Xi = H - H_prev
        H_prev = H
        if name is ControllerName.TDIC:
            d = (imp.b_d * e_pd + imp.k_d * e_p + imp.k_f * e_f) / imp.m_d
            I += d * dt
            s = e_pd + I
            Q = xddd - d
        else:
            e_fl = Kf / om * e_f if e_fl is None else e_fl
            e_fl = a * e_fl + (1 - a) * Kf / om * e_f
            e_fld = Kf * e_f - om * e_fl
            z = e_pd + ups * e_p + e_fl
            zs.append(z)
            z1 = zs[-2] if k >= 1 else z
            z2 = zs[-3] if k >= 2 else z1
            if name is ControllerName.ARETDIC:
                var = z + z1
                zdot_prev = (z1 - z2) / dt
            elif name is ControllerName.ARETDIC_NOZDOT:
                var, zdot_prev = z + z1, 0.0
            else:
                var, zdot_prev = z, 0.0
            inner = var + g.c2 * sig(var, g.rho)
            I += inner * dt
            s = var + g.c1 * I
            W += sign(s) * dt
            Q = (xddd - ups * e_pd - e_fld - zdot_prev - g.c1 * inner
                 - g.k1 * sig(s, 0.5) - g.k2 * sig(s, g.p) - g.k3 / 2 * W)
        if abs(s) > g.mu:
            k_hat += g.gamma * dt * abs(s) / g.mu
        elif k_hat > g.k_m:
            k_hat = max(g.k_m, k_hat - g.gamma * dt * abs(s) / g.mu)
        u = -g.M_tilde * (H + alpha * Xi) + g.M_tilde * Q - g.M_tilde * k_hat * sign(s)
        us.append(u)
        u_prev = applied[k] if applied[k] == applied[k] else u
    return us


@pytest.mark.parametrize("name", ALL)
def test_step_matches_independent_transcription(name: ControllerName) -> None:
    rnd = random.Random(1)
    imp = Impedance()
    inputs = [(rnd.uniform(0, 50), rnd.uniform(0, 500), rnd.uniform(0, 60), rnd.uniform(-10, 10),
               rnd.uniform(-100, 100), rnd.uniform(0, 500)) for _ in range(60)]
    # every third step the loop reports a limited voltage: TDE must use it (docs/reading-decisions.md §3)
    applied = [rnd.uniform(-5, 5) if i % 3 == 0 else math.nan for i in range(60)]
    ctl = make_controller(name, RAW, imp)
    got = []
    for inp, ap in zip(inputs, applied, strict=True):
        got.append(ctl.step(*inp).u_V)
        if ap == ap:
            ctl.applied(ap)
    want = _reference_u_series(name, RAW, imp, inputs, applied)
    assert got == pytest.approx(want, rel=1e-9, abs=1e-9)


# --- closed loop on a plant with H known exactly ---------------------------------------
# TDIC with the paper's m_d feeds back b_d/m_d·ė_p = 2e5·ė_p (20 per step at 10 kHz) and
# chatters between the limits (docs/reading-decisions.md §3); the closed-loop check for TDIC uses an
# impedance a 10 kHz loop can realize. The others use the paper's impedance.
# The filtered ARETDIC keeps a ~0.04 µN force bias here (ξ within 10 % of k_d·e_p, not 2 %):
# k̂ grows while s chatters around 0 and the filtered TDE lags; see docs/controllers.md.
CASES = [
    (ControllerName.TDIC, Impedance(m_d=1.0, b_d=300.0, k_d=500.0, k_f=10000.0), RAW, 0.02),
    (ControllerName.ARTDIC, Impedance(), RAW, 0.02),
    (ControllerName.ARETDIC_I, Impedance(), RAW, 0.02),
    (ControllerName.ARETDIC, Impedance(), Gains(), 0.10),  # needs its (default) derivative filter
    (ControllerName.ARETDIC_NOZDOT, Impedance(), RAW, 0.02),
]


@pytest.mark.parametrize("name,imp,gains,xi_tol", CASES, ids=[c[0].value for c in CASES])
def test_closed_loop_reaches_target_impedance(name: ControllerName, imp: Impedance, gains: Gains,
                                              xi_tol: float) -> None:
    f_d, x_d, k_e = 200.0, 30.0, 5.0
    ctl = make_controller(name, gains, imp)
    x, f, tail = linear_plant_run(ctl, T_s=3.0, f_d=f_d, x_d=x_d, k_e=k_e)
    pred = steady_state(imp, Environment(k_e=k_e, n=1.0), f_d_uN=f_d, x_d_um=x_d)
    e_p, e_f = x - x_d, f - f_d
    assert e_p == pytest.approx(pred.e_ps_um, rel=5e-3)     # eq. 5
    assert e_f == pytest.approx(pred.e_fs_uN, abs=0.05)     # eq. 6 (−0.495 µN)
    xi_static = imp.k_d * e_p + imp.k_f * e_f               # ξ at rest (ë_p = ė_p = 0)
    assert abs(xi_static) < xi_tol * imp.k_d * abs(e_p)     # ξ → 0
    assert statistics.pstdev(tail) < 0.1                    # settled, not chattering


def test_aretdic_without_filter_chatters() -> None:
    """docs/reading-decisions.md §3: σ = z + z(t−Δt) with −ż(t−Δt) in Q is poorly damped at high frequency.

    With raw derivatives the paper's ARETDIC falls into a limit cycle between the voltage
    limits (observed here at 2 kHz, 5 samples a period). This test keeps that finding
    visible: if a change made it disappear, the docs must change too.
    """
    import numpy as np

    ctl = make_controller(ControllerName.ARETDIC, RAW, Impedance())
    _, _, tail = linear_plant_run(ctl, T_s=1.0, f_d=200.0, x_d=30.0, k_e=5.0)
    u = np.asarray(tail)
    at_limits = np.mean((u <= -20.0) | (u >= 150.0))
    spectrum = np.abs(np.fft.rfft(u - u.mean()))
    peak_hz = np.fft.rfftfreq(len(u), DT)[spectrum.argmax()]
    assert at_limits > 0.3
    assert peak_hz > 1000.0


# --- the compiled hot path: one kernel call per step (src/puncture_rt/blocks/controllers/kernel.py) ----
class _KernelLoop:
    """A controller driven through a step kernel on its containers (for ``linear_plant_run``).

    Records every step's six outputs, read from the state container at ``OUT_*``.
    """

    def __init__(self, ctl, step_fn, applied_fn, st, pr) -> None:  # type: ignore[no-untyped-def]
        self.name, self.gains = ctl.name, ctl.gains
        self._step_fn, self._applied_fn, self.st, self.pr = step_fn, applied_fn, st, pr
        self.rows: list[tuple[float, ...]] = []

    def step(self, *args: float):  # type: ignore[no-untyped-def]
        from types import SimpleNamespace

        from puncture_rt.blocks.controllers import kernel as K

        u = self._step_fn(self.st, self.pr, *args)
        st = self.st
        row = (float(u), float(st[K.OUT_U_V]), float(st[K.OUT_S]), float(st[K.OUT_SIGMA]),
               float(st[K.OUT_K_HAT]), float(st[K.OUT_H_HAT]), float(st[K.OUT_XI]))
        self.rows.append(row)
        return SimpleNamespace(u_V=float(u))

    def applied(self, u_V: float) -> None:
        self._applied_fn(self.st, self.pr, u_V)


def _closed_loop_gains(name: ControllerName) -> tuple[Gains, Impedance]:
    case = {c[0]: c for c in CASES}[name]
    return case[2], case[1]


def _rows_equal(a: list[tuple[float, ...]], b: list[tuple[float, ...]]) -> None:
    assert len(a) == len(b)
    for i, (ra, rb) in enumerate(zip(a, b, strict=True)):
        for va, vb in zip(ra, rb, strict=True):
            assert va == vb or abs(va - vb) <= 1e-12 * max(abs(va), abs(vb)) or (va != va and vb != vb), (i, ra, rb)


@pytest.mark.parametrize("name", ALL)
def test_controller_step_compiled_equals_its_python_source(name: ControllerName) -> None:
    """2 s closed loop: ``controller_step`` compiled and its ``py_func`` give the same outputs."""
    import numpy as np

    from puncture_rt.core.compile import jit
    from puncture_rt.blocks.controllers import kernel as K

    if not jit.ENABLED:
        pytest.skip("interpreted path: nothing compiled to compare with")
    gains, imp = _closed_loop_gains(name)
    runs = []
    for step_fn, applied_fn in ((K.controller_step, K.controller_applied),
                                (K.controller_step.py_func, K.controller_applied.py_func)):
        ctl = make_controller(name, gains, imp)
        ctl.on_activate(0.0)
        loop = _KernelLoop(ctl, step_fn, applied_fn, np.array(ctl.state), np.array(ctl.params))
        linear_plant_run(loop, T_s=2.0, f_d=200.0, x_d=30.0, k_e=5.0)  # type: ignore[arg-type]
        runs.append(loop.rows)
    assert len(runs[0]) == 20000
    assert all(r[0] == r[1] for r in runs[0])  # the return value is st[OUT_U_V]
    _rows_equal(runs[0], runs[1])


_SUBPROCESS_LOOP = r"""
import json, sys
sys.path.insert(0, {tests!r})
from _plants import linear_plant_run
from test_controllers import _KernelLoop, _closed_loop_gains
from puncture_rt.core.compile import jit
from puncture_rt.config.controller import ControllerName
from puncture_rt.blocks.controllers import make_controller
from puncture_rt.blocks.controllers import kernel as K
out = {{"compiled": jit.ENABLED}}
for name in ControllerName:
    gains, imp = _closed_loop_gains(name)
    ctl = make_controller(name, gains, imp)
    ctl.on_activate(0.0)
    loop = _KernelLoop(ctl, K.controller_step, K.controller_applied, ctl.state, ctl.params)
    linear_plant_run(loop, T_s=0.2, f_d=200.0, x_d=30.0, k_e=5.0)
    out[name.value] = [list(map(float.hex, r)) for r in loop.rows]
print(json.dumps(out))
"""


def test_compiled_and_interpreted_paths_agree_bitwise() -> None:
    """The same closed loops with ``PUNCTURE_RT_JIT=0`` (every kernel interpreted, list containers)
    and compiled, each in its own process, give bitwise the same outputs."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    from puncture_rt.core.compile import jit

    if not jit.ENABLED:
        pytest.skip("interpreted path only: nothing compiled to compare with")
    code = _SUBPROCESS_LOOP.format(tests=str(Path(__file__).resolve().parent))
    got = {}
    for flag in ("0", "1"):
        env = dict(os.environ, PUNCTURE_RT_JIT=flag)
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        got[flag] = json.loads(proc.stdout)
    assert (got["0"]["compiled"], got["1"]["compiled"]) == (False, True)
    for name in ALL:
        assert got["0"][name.value] == got["1"][name.value], name


@pytest.mark.parametrize("name", ALL)
def test_step_is_one_kernel_call(name: ControllerName, monkeypatch: pytest.MonkeyPatch) -> None:
    """Controller.step makes one call (to controller_step) and never goes through the pieces' wrappers."""
    from puncture_rt.blocks.controllers import kernel as K
    from puncture_rt.blocks.controllers.adaptive import AdaptiveGain as AG
    from puncture_rt.blocks.controllers.filters import Differentiator as D
    from puncture_rt.blocks.controllers.filters import LowPass as LP
    from puncture_rt.blocks.controllers.impedance import ImpedanceFilter as ZF
    from puncture_rt.blocks.controllers.manifolds import ImpedanceManifold as IM
    from puncture_rt.blocks.controllers.manifolds import ItsmManifold as IT
    from puncture_rt.blocks.controllers.reaching import SuperTwistingReachingLaw as R
    from puncture_rt.blocks.controllers.tde import TimeDelayEstimator as T

    rnd = random.Random(3)
    inputs = [(rnd.uniform(0, 50), rnd.uniform(0, 500), rnd.uniform(0, 60), rnd.uniform(-10, 10),
               rnd.uniform(-100, 100), rnd.uniform(0, 500)) for _ in range(50)]
    twin = make_controller(name, Gains(), Impedance())
    want = []
    for inp in inputs:
        o = twin.step(*inp)
        want.append((o.u_V, o.s, o.sigma, o.k_hat, o.H_hat, o.Xi))

    def boom(*_a: object, **_k: object) -> None:
        raise AssertionError("a piece's Python method was called during step")

    for cls, meth in ((LP, "__call__"), (LP, "reset"), (D, "update"), (T, "update"), (T, "applied"),
                      (AG, "update"), (ZF, "update"), (IM, "update"), (IT, "update"), (R, "update")):
        monkeypatch.setattr(cls, meth, boom)
    ctl = make_controller(name, Gains(), Impedance())
    calls = []
    inner = ctl._step

    def counted(*args: float) -> float:
        calls.append(args[:2])
        return inner(*args)  # type: ignore[no-any-return]

    ctl._step = counted
    got = []
    for inp in inputs:
        o = ctl.step(*inp)
        got.append((o.u_V, o.s, o.sigma, o.k_hat, o.H_hat, o.Xi))
        assert o.u_V == ctl.state[K.OUT_U_V]
    assert got == want
    assert len(calls) == 50 and all(c[0] is ctl.state and c[1] is ctl.params for c in calls)


@pytest.mark.parametrize("name", ALL)
def test_containers_keep_their_identity(name: ControllerName) -> None:
    """on_activate, on_gap and set_impedance rewrite the containers in place (the loop keeps references)."""
    from puncture_rt.blocks.controllers import kernel as K
    from puncture_rt.blocks.controllers.tde import TDE_U_PREV

    ctl = make_controller(name, Gains(), Impedance())
    st, pr = ctl.state, ctl.params
    assert len(st) == K.STATE_SIZE and len(pr) == K.PARAMS_SIZE
    fresh = list(ctl.state), list(ctl.params)
    for k in range(100):
        ctl.step(0.01 * k, 300.0, 0.0, 0.0, 0.0, 500.0)
    ctl.on_gap(2)
    ctl.set_impedance(Impedance(m_d=0.0018, b_d=240.0, k_d=106.0, k_f=10000.0), bumpless=True)
    assert list(ctl.params) != fresh[1]          # the new impedance is in the params
    ctl.impedance = Impedance()
    ctl.on_activate(1.25)
    assert ctl.state is st and ctl.params is pr
    assert list(ctl.params) == fresh[1]
    want = list(fresh[0])
    want[K.S_TDE + TDE_U_PREV] = 1.25              # u(t−Δt) = the voltage applied at START
    assert list(ctl.state) == want
    assert ctl.tde.H_hat == 0.0 and ctl.gain.k_hat == Gains().k_hat_initial

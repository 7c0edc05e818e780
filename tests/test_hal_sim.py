"""The simulated plant and the virtual DAQ: integrator accuracy, physics, determinism, timing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from puncture_rt.config.rig import RigConfig
from puncture_rt.config.sim import (
    AmplifierDynamics, BoucWen, Embryo, Load, LoadKind, Membrane, SensorModel, SimPhysics,
)
from puncture_rt.hal.base import AnalogIn, Status
from puncture_rt.hal.sim import Plant, SimDaq
from puncture_rt.hal.rig import Rig
from puncture_rt.hal.sim.physics import expm, zoh

PERIOD_NS = 100_000
DT_S = 1e-4


def _linear_phys(**kw: object) -> SimPhysics:
    """Physics with every nonlinear part off: ideal amplifier, no hysteresis, no contact."""
    args: dict[str, object] = dict(hysteresis=BoucWen(enabled=False), amplifier=AmplifierDynamics(enabled=False),
                                   environment=Membrane(x_e_um=1e9))
    args.update(kw)
    return SimPhysics(**args)  # type: ignore[arg-type]


def _plant(phys: SimPhysics, substeps: int | None = None) -> Plant:
    s = phys.substeps if substeps is None else substeps
    return Plant(phys, out_min_V=-20.0, out_max_V=150.0, gain=15.0, dt_s=DT_S / s)


def _step_response(t: float, U: float, G: float, wn: float, zeta: float) -> float:
    """Analytic x(t) of m·ẍ + b·ẋ + k·x = T_em·U from rest, µm."""
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    return G * U * (1.0 - math.exp(-zeta * wn * t) * (math.cos(wd * t) + zeta * wn / wd * math.sin(wd * t)))


# ---------------------------------------------------------------------- expm / ZOH
def test_expm_matches_closed_forms() -> None:
    a = np.array([[0.0, 2.0], [-2.0, 0.0]])  # rotation: exp = [[cos 2, sin 2], [-sin 2, cos 2]]
    e = expm(a)
    assert np.allclose(e, [[math.cos(2), math.sin(2)], [-math.sin(2), math.cos(2)]], rtol=0, atol=1e-14)
    d = np.diag([1.0, -3.0, 0.5]) * 7.0  # large norm: exercises the squaring
    assert np.allclose(expm(d), np.diag(np.exp(np.diag(d))), rtol=1e-13, atol=0)


def test_zoh_static_gain() -> None:
    # at steady state x = Γ0/(1-Φ00...) ⇒ check the fixed point of the map equals F/k
    p00, p01, p10, p11, g0, g1 = zoh(0.1, 10.0, 1.0e5, 25e-6)
    A = np.array([[p00, p01], [p10, p11]])
    xs = np.linalg.solve(np.eye(2) - A, np.array([g0, g1]) * 1.0e5)
    assert xs[0] == pytest.approx(1.0, rel=1e-12) and abs(xs[1]) < 1e-8


# ---------------------------------------------------------------------- integrator accuracy
@pytest.mark.parametrize("substeps", [1, 4, 7])
def test_free_stage_step_is_exact(substeps: int) -> None:
    phys = _linear_phys(substeps=substeps)
    st = phys.stage
    p = _plant(phys)
    U = 60.0
    p.set_amp_input(U / 15.0)
    wn = 2 * math.pi * st.resonance_hz
    worst = 0.0
    for k in range(1, 301):  # 30 ms ≈ 5 periods of the resonance, checked every sample
        p.step(substeps)
        t = k * DT_S
        ref = _step_response(t, U, st.static_gain_um_per_V, wn, st.damping_ratio)
        worst = max(worst, abs(p.x_um - ref) / (st.static_gain_um_per_V * U))
    assert worst < 1e-9
    assert p.t_s == pytest.approx(300 * DT_S, rel=1e-12)


def test_constant_load_uses_the_loaded_mass() -> None:
    phys = _linear_phys(load=Load(kind=LoadKind.CONSTANT, mass_kg=0.022))
    st = phys.stage
    p = _plant(phys)
    assert p.mass_kg == pytest.approx(0.122)
    assert p.M_true() == pytest.approx(0.122 / st.T_em_uN_per_V)
    U = 30.0
    p.set_amp_input(U / 15.0)
    p.step(4 * 200)
    wn = math.sqrt(st.k_uN_per_um / 0.122)
    zeta = st.b_uN_s_per_um / (2 * math.sqrt(st.k_uN_per_um * 0.122))
    ref = _step_response(200 * DT_S, U, st.static_gain_um_per_V, wn, zeta)
    assert abs(p.x_um - ref) < 1e-9 * U


def test_increasing_load_recomputes_zoh() -> None:
    phys = _linear_phys(load=Load(kind=LoadKind.INCREASING, start_kg=0.005, end_kg=0.011, ramp_s=6.0))
    p = _plant(phys)
    assert p.mass_kg == pytest.approx(0.105)
    p.advance(3.0)
    m_true = 0.1 + 0.008
    assert abs(p.mass_kg - m_true) <= 1.1e-3 * m_true
    p.advance(4.0)
    assert p.mass_kg == pytest.approx(0.111, rel=1.1e-3)


def _nonlinear_run(substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """Position (µm) and contact force (µN) at every control sample of a ramp through a membrane."""
    phys = SimPhysics(substeps=substeps, environment=Membrane(x_e_um=20.0, k_e=0.5, b_e=1e-3, n=1.5))
    p = _plant(phys)
    xs, fs = np.empty(400), np.empty(400)
    for k in range(400):  # 40 ms: a fast ramp to 100 V through the contact, then hold
        u = min(100.0, 100.0 * k / 100)
        p.set_amp_input(u / 15.0)
        p.step(substeps)
        xs[k], fs[k] = p.x_um, p.f_contact_uN
    return xs, fs


def test_nonlinear_integrator_converges_with_substeps() -> None:
    # The error is the worst over the whole trajectory, not at one instant: at a single
    # instant the error terms of different order can cancel (on the 100 Hz stage the
    # end-point error changes sign between 2 and 4 substeps), which says nothing about accuracy.
    x_ref, f_ref = _nonlinear_run(96)
    errs = [float(np.max(np.abs(_nonlinear_run(s)[0] - x_ref))) for s in (1, 2, 4, 8, 16)]
    for coarse, fine in zip(errs, errs[1:]):
        assert fine < 0.75 * coarse
    assert errs[2] < 1e-2  # the default 4 substeps: worst ~5.5 nm over the run, below the 20 nm noise
    f4 = _nonlinear_run(4)[1]
    assert float(np.max(np.abs(f4 - f_ref))) < 2e-3 * float(np.max(f_ref))  # µN: the b_e·δⁿ·ẋ term carries the ẋ error


# ---------------------------------------------------------------------- physics
def test_amplifier_first_order_slew_and_saturation() -> None:
    phys = SimPhysics(hysteresis=BoucWen(enabled=False), environment=Membrane(x_e_um=1e9))
    p = _plant(phys)
    p.set_amp_input(1.0 / 15.0)  # 1 V step: far below the slew limit
    p.step(1)
    wa = 2 * math.pi * phys.amplifier.bandwidth_hz
    assert p.u_piezo_V == pytest.approx(1.0 - math.exp(-wa * 25e-6), rel=1e-12)
    p.reset()
    p.set_amp_input(10.0)  # 150 V step: slew limited at first
    p.step(2)
    assert p.u_piezo_V == pytest.approx(2 * phys.amplifier.slew_V_per_s * 25e-6, rel=1e-12)
    p.set_amp_input(20.0)  # 300 V asked: saturates at out_max
    p.advance(0.01)
    assert p.u_target_V == 150.0 and p.u_piezo_V == pytest.approx(150.0, abs=1e-9)


def test_bouc_wen_loop_width_is_about_ten_percent() -> None:
    phys = SimPhysics(amplifier=AmplifierDynamics(enabled=False), environment=Membrane(x_e_um=1e9))
    p = Plant(phys, out_min_V=-20.0, out_max_V=150.0, gain=15.0, dt_s=DT_S)
    up: dict[int, float] = {}
    dn: dict[int, float] = {}
    n = 3000
    for cyc in range(3):
        for i in range(n):
            frac = i / n
            u = 150.0 * (2 * frac if frac < 0.5 else 2 - 2 * frac)
            p.set_amp_input(u / 15.0)
            p.step(1)
            if cyc == 2:
                (up if frac < 0.5 else dn)[round(u)] = p.x_um
    width = max(dn[k] - up[k] for k in up if k in dn)
    stroke = max(up.values()) - min(up.values())
    assert 0.09 < width / stroke < 0.15
    assert abs(p.h_V) <= 0.3 / (0.02 + 0.01) + 1e-9  # |h| ≤ A/(β+γ)


def test_membrane_hunt_crossley_force() -> None:
    phys = _linear_phys(environment=Membrane(x_e_um=10.0, k_e=0.5, b_e=0.0, n=1.5))
    p = _plant(phys)
    p.set_amp_input(80.0 / 15.0)
    p.advance(1.0)  # settled (50 time constants)
    d = p.x_um - 10.0
    assert d > 0
    assert p.f_contact_uN == pytest.approx(0.5 * d ** 1.5, rel=1e-6)
    # static balance k·x = T_em·u − f_e
    st = phys.stage
    assert st.k_uN_per_um * p.x_um == pytest.approx(st.T_em_uN_per_V * 80.0 - p.f_contact_uN, rel=1e-6)


def test_embryo_puncture_latches_and_force_drops() -> None:
    env = Embryo()
    phys = SimPhysics(environment=env)
    p = _plant(phys)
    f_before = 0.0
    u = 0.0
    for k in range(20_000):  # slow ramp (75 V/s) until the chorion gives way, then hold
        if not p.punctured:
            u = min(150.0, 150.0 * k / 20_000)
            f_before = p.f_contact_uN
        p.set_amp_input(u / 15.0)
        p.step(4)
        if p.punctured and k < 19_999 and f_before > 0:
            f_after = p.f_contact_uN
            break
    assert p.punctured
    assert 0.0 < p.puncture_t_s < 2.0
    assert f_before >= 0.99 * env.puncture_force_uN
    assert f_after < 0.5 * f_before  # the force drops at the puncture
    d = p.x_um - env.x_e_um
    assert d >= env.puncture_depth_min_um
    # held at the puncture voltage: settles on the residual HC force (no friction at rest)
    p.advance(0.5)
    d = p.x_um - env.x_e_um
    assert abs(p.v_um_s) < 1e-3
    assert p.f_contact_uN == pytest.approx(env.residual_fraction * env.k_e * d ** env.n, rel=1e-3)
    assert p.f_contact_uN < 0.5 * env.puncture_force_uN
    # slow retraction: still punctured, friction pulls the needle along (negative force) ...
    t0 = p.t_s
    for k in range(1, 2001):
        p.set_amp_input(max(0.0, u - 0.02 * k) / 15.0)
        p.step(4)
        if p.x_um - env.x_e_um > 0:
            f_retract = p.f_contact_uN
    assert p.punctured and p.puncture_t_s < t0
    # ... and once out (−20 V: below the hysteresis offset), zero force
    p.set_amp_input(-20.0 / 15.0)
    p.advance(0.5)
    assert p.punctured and p.f_contact_uN == 0.0
    assert f_retract < env.residual_fraction * env.k_e * d ** env.n


def test_no_puncture_below_force() -> None:
    phys = SimPhysics(environment=Embryo(puncture_force_uN=5000.0))
    p = _plant(phys)
    for k in range(5000):  # slow ramp to 100 V: ~1.1 mN, below the 5 mN threshold
        p.set_amp_input(min(100.0, 100.0 * k / 4000) / 15.0)
        p.step(4)
    assert p.f_contact_uN > 1000.0
    assert not p.punctured and math.isnan(p.puncture_t_s)


# ---------------------------------------------------------------------- virtual DAQ
def _quiet_rig(**sim_kw: object) -> RigConfig:
    """Default rig with noise-free, unquantized, wide-band sensors."""
    sens = dict(bandwidth_hz=1e12, delay_samples=0, noise_rms=0.0)
    kw: dict[str, object] = dict(quantize=False, force_sensor=SensorModel(**sens),  # type: ignore[arg-type]
                                 position_sensor=SensorModel(**sens))  # type: ignore[arg-type]
    kw.update(sim_kw)
    return RigConfig(sim=SimPhysics(**kw))  # type: ignore[arg-type]


def test_daq_is_deterministic_for_a_seed() -> None:
    def run(seed: int) -> list[tuple[float, float]]:
        d = SimDaq(RigConfig(), PERIOD_NS, seed)
        a = AnalogIn()
        out = []
        for k in range(1, 5001):
            d.write(3.0 if k > 100 else 0.0)
            d.read(k * PERIOD_NS, a)
            out.append((a.force_V, a.position_V))
        return out

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_daq_advances_by_elapsed_time_holding_the_last_voltage() -> None:
    rig = _quiet_rig()
    d = SimDaq(rig, PERIOD_NS, 0)
    a = AnalogIn()
    d.write(2.0)
    # an arbitrary wall-clock gap: 1.23456 ms = 49 substeps of 25 µs + 9.56 µs
    assert d.read(1_234_560, a) is Status.OK
    assert d.t_ns == 49 * 25_000 and a.t_ns == 49 * 25_000
    ref = Plant(rig.sim, out_min_V=-20.0, out_max_V=150.0, gain=15.0, dt_s=25e-6)  # type: ignore[arg-type]
    ref.set_amp_input(2.0)
    ref.step(49)
    assert d.physics.x_um == ref.x_um and d.physics.u_piezo_V == ref.u_piezo_V
    # the remainder is carried, not lost: 15.44 µs more completes one more substep
    d.read(1_234_560 + 15_440, a)
    assert d.t_ns == 50 * 25_000
    # a read at an unchanged time does not advance the plant
    x = d.physics.x_um
    d.read(1_250_000, a)
    assert d.physics.x_um == x
    # a large gap (10 ms) holding the same command
    d.read(11_250_000, a)
    ref.step(1 + 400)
    assert d.physics.x_um == pytest.approx(ref.x_um, rel=1e-12)
    assert a.position_V == pytest.approx(ref.x_um / rig.position_sensor.um_per_V, rel=1e-12)


def test_position_delay_is_one_sample() -> None:
    sens = dict(bandwidth_hz=1e12, noise_rms=0.0)
    rig = _quiet_rig(position_sensor=SensorModel(delay_samples=1, **sens))  # type: ignore[arg-type]
    d = SimDaq(rig, PERIOD_NS, 0)
    a = AnalogIn()
    d.write(4.0)
    xs = []
    for k in range(1, 30):
        d.read(k * PERIOD_NS, a)
        xs.append(d.physics.x_um)
        if k >= 2:
            assert a.position_V * 25.0 == pytest.approx(xs[-2], rel=1e-12)


def test_sensor_noise_and_quantization() -> None:
    d = SimDaq(RigConfig(), PERIOD_NS, 3)
    a = AnalogIn()
    fs, xs = [], []
    for k in range(1, 20_001):
        d.read(k * PERIOD_NS, a)
        fs.append(a.force_V * 200.0)
        xs.append(a.position_V * 25.0)
    lsb = 20.0 / 65536
    assert all(abs(v / 200.0 / lsb - round(v / 200.0 / lsb)) < 1e-6 for v in fs[:100])
    assert np.std(fs) == pytest.approx(0.5, rel=0.05)
    assert np.std(xs) == pytest.approx(0.02, rel=0.1)


def test_position_out_of_range_raises_alarm() -> None:
    rig = _quiet_rig(stage=SimPhysics().stage.model_copy(update={"static_gain_um_per_V": 2.0}))
    d = SimDaq(rig, PERIOD_NS, 0)
    a = AnalogIn()
    d.write(10.0)  # 150 V × 2 µm/V = 300 µm (less up to 10 V of hysteresis: ≥ 280 µm) > 240 µm range
    d.read(400_000_000, a)  # settled: e^(−ζ·ωn·t) < 1e-5 at 100 Hz, ζ = 0.05
    assert d.physics.x_um > 240.0
    assert a.position_alarm and a.position_V == pytest.approx(10.0, abs=1e-3)  # invalid_V clipped at the rail


def test_write_quantizes_the_output() -> None:
    d = SimDaq(RigConfig(), PERIOD_NS, 0)
    lsb = 20.0 / 65536
    d.write(1.00001)
    assert d.last_write_V == pytest.approx(round(1.00001 / lsb) * lsb, abs=1e-15)
    d.write(12.0)
    assert d.last_write_V == pytest.approx(10.0 - lsb)
    assert d.write(math.nan) is Status.ERROR


def test_stiff_rig_is_the_default_with_a_160hz_stage() -> None:
    """hal/sim-stiff.toml differs from the default rig only in its name and resonance (docs/sim.md)."""
    import tomllib
    from pathlib import Path

    with (Path(__file__).resolve().parent.parent / "hal" / "sim-stiff.toml").open("rb") as fh:
        stiff = RigConfig.model_validate(tomllib.load(fh))
    assert stiff.sim is not None and stiff.sim.stage.resonance_hz == 160.0
    same = RigConfig().model_copy(update={"name": stiff.name, "sim": RigConfig().sim.model_copy(  # type: ignore[union-attr]
        update={"stage": stiff.sim.stage})})
    assert stiff == same
    assert 0.105e-5 / stiff.sim.stage.M_true() == pytest.approx(1.061, abs=1e-3)


def _zoh_closed_form(m: float, b: float, k: float, dt: float) -> tuple[float, ...]:
    """Φ, Γ of the underdamped m·ẍ + b·ẋ + k·x = F in closed form."""
    wn = math.sqrt(k / m)
    z = b / (2.0 * math.sqrt(k * m))
    wd = wn * math.sqrt(1.0 - z * z)
    e, c, s = math.exp(-z * wn * dt), math.cos(wd * dt), math.sin(wd * dt)
    p00, p01 = e * (c + z * wn / wd * s), e * s / wd
    p10, p11 = -e * wn * wn / wd * s, e * (c - z * wn / wd * s)
    return p00, p01, p10, p11, (1.0 - p00) / k, -p10 / k


@pytest.mark.parametrize("m, b, k, dt", [(0.1, 10.0, 1.0e5, 25e-6), (0.122, 3.2, 3.9e4, 1e-4),
                                         (0.1, 3.1, 3.9e4, 1e-3)])  # 7, 3 and 11 squarings
def test_zoh_kernel_matches_expm_and_the_closed_form(m: float, b: float, k: float, dt: float) -> None:
    """The scalar ZOH kernel is the series of `expm` written out for the 2×2 stage: same to ~1e-14."""
    aug = np.zeros((3, 3))
    aug[0, 1], aug[1, 0], aug[1, 1], aug[1, 2] = 1.0, -k / m, -b / m, 1.0 / m
    e = expm(aug * dt)
    ref = (e[0, 0], e[0, 1], e[1, 0], e[1, 1], e[0, 2], e[1, 2])
    exact = _zoh_closed_form(m, b, k, dt)
    got = zoh(m, b, k, dt)
    scale = (1.0, dt, 1.0 / dt, 1.0, dt * dt / m, dt / m)  # each entry's natural size
    for g, r, x, s in zip(got, ref, exact, scale):
        assert abs(g - r) <= 1e-12 * s
        assert abs(g - x) <= 1e-12 * s


# ---------------------------------------------------------------------- compiled vs interpreted
def _on_lists(d: SimDaq, r: Rig) -> None:
    """Give a fresh SimDaq + Rig the interpreted path's containers (Python lists of floats)."""
    def lst(buf: object) -> list[float]:
        return [float(v) for v in buf]  # type: ignore[attr-defined]

    d.state, d.params, d._ain = lst(d.state), lst(d.params), lst(d._ain)
    nz = d.noise
    nz._state = d.state
    nz.noise_f, nz.noise_x, nz._next_f, nz._next_x = lst(nz.noise_f), lst(nz.noise_x), lst(nz._next_f), lst(nz._next_x)
    d.physics.state, d.physics.params = lst(d.physics.state), lst(d.physics.params)
    r.params, r._ainb, r._mb = lst(r.params), lst(r._ainb), lst(r._mb)
    r.force.pr = r.position.pr = r.amplifier.pr = r.params


def _cycles(r: Rig, n: int) -> list[tuple[float, ...]]:
    from puncture_rt.hal.base import Measurement

    d = r.backend
    assert isinstance(d, SimDaq)
    m = Measurement()
    out: list[tuple[float, ...]] = []
    for k in range(1, n + 1):
        t = k * PERIOD_NS + (37 * k % 5) * 11_111  # irregular: the plant advances 3..6 substeps
        r.read(t, m)
        u = 60.0 + 70.0 * math.sin(k * 3e-3) + (200.0 if k % 997 == 0 else 0.0)  # clamped spikes
        r.write(math.nan if k % 1500 == 0 else u)
        ph = d.physics
        out.append((m.f_uN, m.x_um, float(m.f_valid), float(m.x_valid), float(m.t_ns), r.applied_u_V,
                    d.last_write_V, ph.x_um, ph.v_um_s, ph.u_piezo_V, ph.h_V, ph.f_contact_uN, ph.t_s,
                    float(ph.punctured), ph.puncture_t_s, ph.mass_kg))
        if k == n // 2:
            assert r.tare(50) is Status.OK
    return out


@pytest.mark.skipif(not __import__("puncture_rt.core.compile.jit", fromlist=["ENABLED"]).ENABLED, reason="compiled path off")
@pytest.mark.parametrize("sim", [
    SimPhysics(),
    SimPhysics(environment=Embryo()),
    SimPhysics(load=Load(kind=LoadKind.INCREASING, gravity_axis=True), substeps=7),
], ids=["default", "embryo", "increasing-load"])
def test_compiled_and_interpreted_kernels_agree_bitwise(sim: SimPhysics, monkeypatch: pytest.MonkeyPatch) -> None:
    """20 000 read/write cycles through the compiled kernels and through their `.py_func` on lists: equal."""
    import puncture_rt.config.sim as config_sim
    import puncture_rt.hal.drivers as drivers
    import puncture_rt.hal.convert as convert_mod
    import puncture_rt.hal.rig as rig_mod
    import puncture_rt.hal.sim.daq as daq
    import puncture_rt.hal.sim.physics as physics
    import puncture_rt.hal.sim.zoh as zoh_mod

    cfg = RigConfig(sim=sim)
    n = 20_000
    compiled = _cycles(Rig(SimDaq(cfg, PERIOD_NS, 5), cfg), n)
    kernels = 0
    for mod in (config_sim, drivers, convert_mod, rig_mod, daq, physics, zoh_mod):
        for name, obj in list(vars(mod).items()):
            if hasattr(obj, "py_func"):
                monkeypatch.setattr(mod, name, obj.py_func)
                kernels += 1
    assert kernels >= 15
    d = SimDaq(cfg, PERIOD_NS, 5)
    r = Rig(d, cfg)
    _on_lists(d, r)
    interpreted = _cycles(r, n)
    assert len(compiled) == len(interpreted) == n
    for k, (a, b) in enumerate(zip(compiled, interpreted)):
        assert a == b or all(x == y or (x != x and y != y) for x, y in zip(a, b)), (k, a, b)
    if sim.environment.kind == "embryo":
        assert compiled[-1][13] == 1.0  # the run did puncture: the latch is compared too


def _ramp_to(p: Plant, u_from_V: float, u_to_V: float, until_x_um: float | None = None) -> float:
    """Ramp the piezo voltage at 75 V/s (slow against the 100 Hz stage); stop early below ``until_x_um``."""
    n = max(1, int(abs(u_to_V - u_from_V) / 75.0 * 10_000))
    u = u_from_V
    for k in range(1, n + 1):
        u = u_from_V + (u_to_V - u_from_V) * k / n
        p.set_amp_input(u / 15.0)
        p.step(4)
        if until_x_um is not None and p.x_um < until_x_um:
            break
    return u


def _puncture_and_withdraw(p: Plant, withdraw_V: float) -> float:
    """Ramp in until the chorion gives way, then slowly back to ``withdraw_V``; the largest force before."""
    f_peak = 0.0
    u = 0.0
    for k in range(40_000):
        if p.punctured:
            break
        u = min(150.0, 150.0 * k / 20_000)
        p.set_amp_input(u / 15.0)
        p.step(4)
        f_peak = max(f_peak, p.f_contact_uN)
    assert p.punctured
    _ramp_to(p, u, withdraw_V)
    p.advance(0.2)
    return f_peak


def test_dish_puts_the_next_embryo_under_the_needle_once_it_is_out() -> None:
    from puncture_rt.config.sim import EmbryoDish

    env = Embryo(x_e_um=10.0, dish=EmbryoDish(count=3, clearance_um=5.0))
    dish = env.dish_draws(7)
    p = Plant(SimPhysics(environment=env), out_min_V=-20.0, out_max_V=150.0, gain=15.0, dt_s=25e-6, seed=7)
    assert p.dish == dish and p.embryo_index == 0
    f0 = _puncture_and_withdraw(p, 30.0)
    v = _ramp_to(p, 30.0, -20.0, until_x_um=8.0)  # out of contact, but less than 5 µm behind the surface
    p.set_amp_input(v / 15.0)
    p.advance(0.2)
    assert 5.0 < p.x_um < 10.0 and p.f_contact_uN == 0.0
    assert f0 >= 0.99 * dish[0][1] and p.punctured and p.embryo_index == 0
    _ramp_to(p, v, -20.0)  # back behind the clearance: the dish moves on
    p.advance(0.2)
    assert not p.punctured and p.embryo_index == 1
    f1 = _puncture_and_withdraw(p, -20.0)
    assert f1 >= 0.99 * dish[1][1]
    assert p.embryo_index == 2
    _puncture_and_withdraw(p, -20.0)
    assert p.embryo_index == 0  # after the last, the first again

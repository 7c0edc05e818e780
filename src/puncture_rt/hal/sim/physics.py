"""The simulated plant: amplifier, Bouc–Wen hysteresis, piezo stage and contact environment.

Units are µm, µN, V, s and kg. With mass in kg and acceleration in µm/s², F = m·a holds
in µN unchanged (1 kg·µm/s² = 1 µN), so stiffness is in µN/µm (= N/m).

Stage, eq. (1) of the paper with the hysteresis written out::

    m·ẍ + b·ẋ + k·x = g(t)·T_em·(u − h) − f_e − w + f_d(t) − f_c·sat(ẋ/ε),     m = m_stage + m_load(t)

where ``u`` is the piezo voltage (amplifier output), ``h`` the Bouc–Wen hysteresis
voltage, ``f_e`` the contact force and ``w`` the load's weight (only when
``load.gravity_axis``; +x then points against gravity). ``g``, ``f_d`` and ``f_c`` are
the ``[sim.disturbance]`` terms (:class:`~puncture_rt.config.sim.Disturbance`): piezo
gain drift, a force on the stage and Coulomb friction; all off by default, and then the
plant does not evaluate them (the arithmetic is that of the plant without them).

Integrator
----------
Each control period is split into ``substeps`` substeps of length ``dt``. The linear
stage is advanced with its *exact* zero-order-hold discretization
``s⁺ = Φ·s + Γ·F`` (``s = [x, ẋ]``), Φ and Γ taken from the matrix exponential of the
augmented matrix ``[[A, B], [0, 0]]·dt`` (scaling-and-squaring Taylor series, computed
at setup and again whenever the moving mass has changed by more than 0.1 %).
The generalized force ``F`` is held over each substep; its nonlinear parts (contact,
hysteresis) are evaluated at the start of the substep (Bouc–Wen: Heun's method on the
voltage increment, its mean over the substep used), the amplifier output enters as its
exact mean over the substep. With every nonlinear part switched off the scheme is
exact for a piecewise-constant command; with them on it converges with ``substeps``
(tests/test_hal_sim.py checks both).

Compiled path
-------------
The substep loop, the mass update and the ZOH are kernels (:mod:`puncture_rt.core.compile.jit`) over
two flat containers, :attr:`Plant.state` (indices ``S_*``) and :attr:`Plant.params`
(``P_*``); :func:`plant_run` is :meth:`Plant.step`, :func:`plant_set_input` is
:meth:`Plant.set_amp_input`, and :class:`Plant` is a thin wrapper whose attributes read
the state container. Φ and Γ come from the kernel
:func:`~puncture_rt.hal.sim.zoh.zoh_into`, the scaling-and-squaring series of the numpy
:func:`expm` written out in scalars: it agrees with it to about one ulp, not bit for bit
(numpy's matrix products may sum, or fuse, in another order), so results differ from
the numpy-expm plant in the last bits. Everything
else is the arithmetic of the interpreted plant, in the same order.
"""

from __future__ import annotations

import math

from puncture_rt.core.compile import jit
from puncture_rt.config.sim import Embryo, LoadKind, SimPhysics, gain_factor, ramp_mass_kg
from puncture_rt.hal.sim.zoh import expm, zoh, zoh_into
from puncture_rt.hal.sim.slots import (
    S_T, S_X, S_V, S_U, S_H, S_F, S_TARGET, S_PUNCTURED, S_PUNCTURE_T, S_M_USED, S_WEIGHT, S_ZOH, S_EMBRYO,
    S_KE, S_PF, S_SIZE, P_DT, P_GAIN, P_OUT_MIN, P_OUT_MAX, P_K, P_B, P_T, P_M_STAGE, P_AMP_ON, P_AMP_A,
    P_AMP_MEAN_C, P_SLEW, P_HYST_ON, P_BW_A, P_BW_B, P_BW_G, P_EMBRYO, P_KE, P_BE, P_NE, P_XE, P_PF, P_PD,
    P_RES, P_FRIC, P_GRAVITY, P_MASS_VARIES, P_LOAD_RAMPS, P_LOAD_KG, P_LOAD_START, P_LOAD_END,
    P_LOAD_RAMP_S, P_DIST_ON, P_DIST_BIAS, P_DIST_AMP, P_DIST_W, P_DRIFT_FRAC, P_DRIFT_TAU, P_COULOMB,
    P_DISH_N, P_DISH_CLEAR, P_SIZE)
from puncture_rt.core.compile.jit import FloatBuf, njit

__all__ = ["FRICTION_V_EPS_UM_S", "G_UM_S2", "MASS_CHUNK", "MASS_RTOL", "Plant", "expm", "plant_contact",
           "plant_reset", "plant_run", "plant_set_input", "plant_update_mass", "zoh", "zoh_into"]

#: Standard gravity, µm/s² (9.80665 m/s²).
G_UM_S2: float = 9.80665e6
#: Speed below which the post-puncture friction is ramped linearly to zero, µm/s.
FRICTION_V_EPS_UM_S: float = 1.0
#: Relative change of the moving mass that triggers a new Φ, Γ.
MASS_RTOL: float = 1.0e-3
#: Substeps between two mass updates when the load grows.
MASS_CHUNK: int = 16



@njit
def _mass_kg(ppr: FloatBuf, t_s: float) -> float:
    """Moving mass at ``t_s``: stage plus load, kg."""
    if ppr[P_LOAD_RAMPS] != 0.0:
        return ppr[P_M_STAGE] + ramp_mass_kg(ppr[P_LOAD_START], ppr[P_LOAD_END], ppr[P_LOAD_RAMP_S], t_s)
    return ppr[P_M_STAGE] + ppr[P_LOAD_KG]


@njit
def plant_update_mass(pst: FloatBuf, ppr: FloatBuf) -> None:
    """Recompute Φ, Γ and the load's weight when the mass moved by more than MASS_RTOL."""
    m = _mass_kg(ppr, pst[S_T])
    if not (abs(m - pst[S_M_USED]) <= MASS_RTOL * m):
        pst[S_M_USED] = m
        zoh_into(pst, S_ZOH, m, ppr[P_B], ppr[P_K], ppr[P_DT])
        extra = m - ppr[P_M_STAGE]
        pst[S_WEIGHT] = extra * G_UM_S2 if ppr[P_GRAVITY] != 0.0 else 0.0


@njit
def _hc_force(d: float, v: float, ke: float, be: float, ne: float) -> float:
    """Hunt–Crossley force ``k_e·dⁿ + b_e·dⁿ·v`` at penetration ``d`` > 0 (µm), speed ``v`` (µm/s), ≥ 0, µN.

    For the Hertzian n = 1.5 (the default rigs) dⁿ is d·√d: a fifth of the cost of the
    power, evaluated four times a tick.
    """
    dn = d * math.sqrt(d) if ne == 1.5 else d ** ne
    f = ke * dn + be * dn * v
    if f < 0.0:
        f = 0.0
    return f


@njit
def _punctured_force(f: float, v: float, res: float, fric: float) -> float:
    """After the puncture: the residual fraction of the HC force ``f`` plus sliding friction, µN."""
    fr = v / FRICTION_V_EPS_UM_S
    fr = 1.0 if fr > 1.0 else (-1.0 if fr < -1.0 else fr)
    return res * f + fric * fr


@njit
def _embryo_load(pst: FloatBuf, ppr: FloatBuf, i: int) -> None:
    """Put embryo ``i`` of the dish (or, without one, the environment's) under the needle, intact."""
    pst[S_EMBRYO] = float(i)
    if ppr[P_DISH_N] > 0.0:
        pst[S_KE] = ppr[P_SIZE + 2 * i]
        pst[S_PF] = ppr[P_SIZE + 2 * i + 1]
    else:
        pst[S_KE] = ppr[P_KE]
        pst[S_PF] = ppr[P_PF]
    pst[S_PUNCTURED] = 0.0
    pst[S_PUNCTURE_T] = math.nan


@njit
def _next_embryo(pst: FloatBuf, ppr: FloatBuf) -> None:
    """The dish moves on: the next embryo (after the last, the first) comes under the needle."""
    i = int(pst[S_EMBRYO]) + 1
    _embryo_load(pst, ppr, 0 if i >= int(ppr[P_DISH_N]) else i)


@njit
def plant_contact(pst: FloatBuf, ppr: FloatBuf, x: float, v: float) -> float:
    """Contact force at (x, v) without latching a puncture, µN."""
    d = x - ppr[P_XE]
    if d <= 0.0:
        return 0.0
    f = _hc_force(d, v, pst[S_KE], ppr[P_BE], ppr[P_NE])
    if pst[S_PUNCTURED] != 0.0:
        f = _punctured_force(f, v, ppr[P_RES], ppr[P_FRIC])
    return f


@njit
def plant_set_input(pst: FloatBuf, ppr: FloatBuf, daq_V: float) -> None:
    """Amplifier input, DAQ V → saturated target output ``gain·input``, V (NaN → 0 V)."""
    u = daq_V * ppr[P_GAIN]
    if u != u:
        u = 0.0
    lo = ppr[P_OUT_MIN]
    hi = ppr[P_OUT_MAX]
    t = u if u > lo else lo      # max(lo, u)
    pst[S_TARGET] = t if t < hi else hi  # min(hi, ·)


# (96 lines: the plant's substep loop is one compiled kernel, its state held in locals for
# the whole loop; split, each piece would load and store the state per substep: the hot path)
@njit
def _plant_substeps(pst: FloatBuf, ppr: FloatBuf, n: int) -> None:
    """``n`` substeps at the present Φ, Γ, holding the amplifier target."""
    x = pst[S_X]
    v = pst[S_V]
    u = pst[S_U]
    h = pst[S_H]
    f = pst[S_F]
    tgt = pst[S_TARGET]
    p00 = pst[S_ZOH]
    p01 = pst[S_ZOH + 1]
    p10 = pst[S_ZOH + 2]
    p11 = pst[S_ZOH + 3]
    g0 = pst[S_ZOH + 4]
    g1 = pst[S_ZOH + 5]
    T = ppr[P_T]
    w = pst[S_WEIGHT]
    amp_on = ppr[P_AMP_ON] != 0.0
    a_amp = ppr[P_AMP_A]
    c_mean = ppr[P_AMP_MEAN_C]
    slew = ppr[P_SLEW]
    hyst = ppr[P_HYST_ON] != 0.0
    bw_a = ppr[P_BW_A]
    bw_b = ppr[P_BW_B]
    bw_g = ppr[P_BW_G]
    ke = pst[S_KE]
    be = ppr[P_BE]
    ne = ppr[P_NE]
    xe = ppr[P_XE]
    res = ppr[P_RES]
    fric = ppr[P_FRIC]
    embryo = ppr[P_EMBRYO] != 0.0
    punctured = pst[S_PUNCTURED] != 0.0
    dist = ppr[P_DIST_ON] != 0.0
    t0 = pst[S_T]
    d_bias = ppr[P_DIST_BIAS]
    d_amp = ppr[P_DIST_AMP]
    d_w = ppr[P_DIST_W]
    coul = ppr[P_COULOMB]
    if dist:
        # the gain drifts over tens of s: held over one call (a control period)
        T = T * gain_factor(ppr[P_DRIFT_FRAC], ppr[P_DRIFT_TAU], t0)
    for i in range(n):
        # amplifier: exact first-order step, then the slew limit
        if amp_on:
            e0 = tgt - u
            u1 = tgt - e0 * a_amp
            um = tgt - e0 * c_mean
            du = u1 - u
            if du > slew:
                u1 = u + slew
                um = u + 0.5 * slew
            elif du < -slew:
                u1 = u - slew
                um = u - 0.5 * slew
        else:
            u1 = tgt
            um = tgt
        # Bouc–Wen on the voltage increment
        if hyst:
            # Heun (2nd order) in the voltage increment
            du = u1 - u
            adu = abs(du)
            k1 = bw_a * du - bw_b * adu * h - bw_g * du * abs(h)
            hp = h + k1
            h1 = h + 0.5 * (k1 + bw_a * du - bw_b * adu * hp - bw_g * du * abs(hp))
            hm = 0.5 * (h + h1)
            h = h1
        else:
            hm = 0.0
        F = T * (um - hm) - f - w
        if dist:
            fr = v / FRICTION_V_EPS_UM_S
            fr = 1.0 if fr > 1.0 else (-1.0 if fr < -1.0 else fr)
            F += d_bias + d_amp * math.sin(d_w * (t0 + i * ppr[P_DT])) - coul * fr
        x, v = p00 * x + p01 * v + g0 * F, p10 * x + p11 * v + g1 * F
        u = u1
        # contact at the new state (held over the next substep)
        d = x - xe
        if d > 0.0:
            f = _hc_force(d, v, ke, be, ne)
            if embryo:
                if punctured:
                    f = _punctured_force(f, v, res, fric)
                elif f >= pst[S_PF] and d >= ppr[P_PD]:
                    punctured = True
                    pst[S_PUNCTURED] = 1.0
                    pst[S_PUNCTURE_T] = pst[S_T] + (i + 1) * ppr[P_DT]
                    f = _punctured_force(f, v, res, fric)
        else:
            f = 0.0
            if punctured and ppr[P_DISH_N] > 0.0 and d < -ppr[P_DISH_CLEAR]:
                punctured = False
                _next_embryo(pst, ppr)
                ke = pst[S_KE]
    pst[S_X] = x
    pst[S_V] = v
    pst[S_U] = u
    pst[S_H] = h
    pst[S_F] = f
    pst[S_T] += n * ppr[P_DT]


@njit
def plant_run(pst: FloatBuf, ppr: FloatBuf, n: int) -> None:
    """:meth:`Plant.step`: ``n`` substeps (≤ 0: nothing); a growing load updates Φ, Γ every MASS_CHUNK."""
    if n <= 0:
        return
    if ppr[P_MASS_VARIES] == 0.0:
        _plant_substeps(pst, ppr, n)
        return
    while n > 0:
        k = MASS_CHUNK if n > MASS_CHUNK else n
        plant_update_mass(pst, ppr)
        _plant_substeps(pst, ppr, k)
        n -= k


@njit
def plant_reset(pst: FloatBuf, ppr: FloatBuf) -> None:
    """Rest at t = 0: x = v = u = h = 0, intact environment, Φ, Γ for the mass at t = 0."""
    pst[S_T] = 0.0
    pst[S_X] = 0.0
    pst[S_V] = 0.0
    pst[S_U] = 0.0
    pst[S_H] = 0.0
    pst[S_TARGET] = 0.0
    _embryo_load(pst, ppr, 0)
    pst[S_M_USED] = math.nan
    plant_update_mass(pst, ppr)
    pst[S_F] = plant_contact(pst, ppr, pst[S_X], pst[S_V])


class Plant:
    """The simulated rig's mechanics, advanced in whole substeps (a wrapper of the kernels).

    Parameters
    ----------
    phys
        The ``[sim]`` table of the rig file.
    out_min_V, out_max_V
        Amplifier output range (saturation), piezo V.
    gain
        Amplifier voltage gain, V/V (the DAQ-side input is multiplied by it).
    dt_s
        Substep length, s (control period / substeps).

    Attributes
    ----------
    state, params
        The flat containers the kernels work on (indices ``S_*``, ``P_*``); never replaced.
    x_um, v_um_s
        True stage position, µm, and velocity, µm/s.
    u_piezo_V
        True amplifier output (piezo voltage), V.
    h_V
        Bouc–Wen hysteresis state, V.
    f_contact_uN
        Contact force at the current state, µN (what an ideal force sensor reads).
    t_s
        Plant time, s.
    punctured
        Embryo only: the chorion has given way (latched).
    puncture_t_s
        Time of the puncture, s (NaN before).
    """

    def __init__(self, phys: SimPhysics, *, out_min_V: float, out_max_V: float, gain: float, dt_s: float,
                 seed: int = 0) -> None:
        self.phys = phys
        self.dt_s = float(dt_s)
        st = phys.stage
        amp = phys.amplifier
        wa_dt = 2.0 * math.pi * amp.bandwidth_hz * self.dt_s
        amp_a = math.exp(-wa_dt)
        bw = phys.hysteresis
        env = phys.environment
        if isinstance(env, Embryo):
            pf, pd, res, fric = env.puncture_force_uN, env.puncture_depth_min_um, env.residual_fraction, env.friction_uN
        else:
            pf = pd = res = fric = 0.0
        ld = phys.load
        pr = [0.0] * P_SIZE
        pr[P_DT] = self.dt_s
        pr[P_GAIN] = float(gain)
        pr[P_OUT_MIN] = float(out_min_V)
        pr[P_OUT_MAX] = float(out_max_V)
        pr[P_K] = st.k_uN_per_um
        pr[P_B] = st.b_uN_s_per_um
        pr[P_T] = st.T_em_uN_per_V
        pr[P_M_STAGE] = st.mass_kg
        pr[P_AMP_ON] = 1.0 if amp.enabled else 0.0
        pr[P_AMP_A] = amp_a
        pr[P_AMP_MEAN_C] = (1.0 - amp_a) / wa_dt if wa_dt > 0.0 else 1.0
        pr[P_SLEW] = amp.slew_V_per_s * self.dt_s
        pr[P_HYST_ON] = 1.0 if bw.enabled else 0.0
        pr[P_BW_A], pr[P_BW_B], pr[P_BW_G] = bw.A, bw.beta, bw.gamma
        pr[P_EMBRYO] = 1.0 if isinstance(env, Embryo) else 0.0
        pr[P_KE], pr[P_BE], pr[P_NE], pr[P_XE] = env.k_e, env.b_e, env.n, env.x_e_um
        pr[P_PF], pr[P_PD], pr[P_RES], pr[P_FRIC] = pf, pd, res, fric
        pr[P_GRAVITY] = 1.0 if ld.gravity_axis else 0.0
        pr[P_MASS_VARIES] = 1.0 if ld.kind is LoadKind.INCREASING and ld.end_kg != ld.start_kg else 0.0
        pr[P_LOAD_RAMPS] = 1.0 if ld.kind is LoadKind.INCREASING else 0.0
        pr[P_LOAD_KG] = ld.mass_kg if ld.kind is LoadKind.CONSTANT else 0.0
        pr[P_LOAD_START], pr[P_LOAD_END], pr[P_LOAD_RAMP_S] = ld.start_kg, ld.end_kg, ld.ramp_s
        ds = phys.disturbance
        pr[P_DIST_ON] = 1.0 if ds.active else 0.0
        pr[P_DIST_BIAS], pr[P_DIST_AMP] = ds.force_bias_uN, ds.force_amplitude_uN
        pr[P_DIST_W] = 2.0 * math.pi * ds.force_freq_hz
        pr[P_DRIFT_FRAC], pr[P_DRIFT_TAU] = ds.gain_drift_frac, ds.gain_drift_tau_s
        pr[P_COULOMB] = ds.coulomb_friction_uN
        #: the dish's embryos, (k_e µN/µmⁿ, puncture force µN) each, drawn from the seed ([] without a dish)
        self.dish: list[tuple[float, float]] = env.dish_draws(seed) if isinstance(env, Embryo) else []
        if self.dish:
            pr[P_DISH_N] = float(len(self.dish))
            pr[P_DISH_CLEAR] = env.dish.clearance_um if isinstance(env, Embryo) and env.dish else 0.0
            pr += [v for ke_pf in self.dish for v in ke_pf]
        self.params: FloatBuf = jit.floats(pr)
        self.state: FloatBuf = jit.zeros(S_SIZE)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Return to rest at t = 0: x = v = u = h = 0, intact environment."""
        plant_reset(self.state, self.params)

    @property
    def t_s(self) -> float:
        """Plant time, s."""
        return float(self.state[S_T])

    @property
    def x_um(self) -> float:
        """True stage position, µm."""
        return float(self.state[S_X])

    @property
    def v_um_s(self) -> float:
        """True stage velocity, µm/s."""
        return float(self.state[S_V])

    @property
    def u_piezo_V(self) -> float:
        """True amplifier output (piezo voltage), V."""
        return float(self.state[S_U])

    @property
    def h_V(self) -> float:
        """Bouc–Wen hysteresis state, V."""
        return float(self.state[S_H])

    @property
    def f_contact_uN(self) -> float:
        """Contact force at the current state, µN."""
        return float(self.state[S_F])

    @property
    def punctured(self) -> bool:
        """Embryo only: the chorion has given way (latched)."""
        return bool(self.state[S_PUNCTURED] != 0.0)

    @property
    def puncture_t_s(self) -> float:
        """Time of the puncture, s (NaN before)."""
        return float(self.state[S_PUNCTURE_T])

    @property
    def embryo_index(self) -> int:
        """The embryo under the needle: its index in the dish (0 without one)."""
        return int(self.state[S_EMBRYO])

    @property
    def mass_kg(self) -> float:
        """Moving mass the integrator currently uses, kg."""
        return float(self.state[S_M_USED])

    def M_true(self) -> float:
        """The plant's true M = m/(g·T_em) at the current load and gain drift, V·s²/µm (compare with M̃)."""
        p = self.params
        g = gain_factor(p[P_DRIFT_FRAC], p[P_DRIFT_TAU], self.state[S_T]) if p[P_DIST_ON] != 0.0 else 1.0
        return float(_mass_kg(p, self.state[S_T])) / (float(p[P_T]) * float(g))

    # ------------------------------------------------------------------ input
    def set_amp_input(self, daq_V: float) -> None:
        """Set the amplifier input, DAQ volts; the target output is gain·input, saturated.

        Parameters
        ----------
        daq_V
            Amplifier input, V (a NaN is treated as 0 V).
        """
        plant_set_input(self.state, self.params, float(daq_V))

    @property
    def u_target_V(self) -> float:
        """The amplifier's (saturated) target output, piezo V."""
        return float(self.state[S_TARGET])

    # ------------------------------------------------------------------ stepping
    def advance(self, dt_s: float) -> int:
        """Advance by ``dt_s`` rounded to whole substeps, holding the amplifier input.

        Parameters
        ----------
        dt_s
            Time to advance, s.

        Returns
        -------
        int
            Substeps taken.
        """
        n = int(round(dt_s / self.dt_s))
        self.step(n)
        return n

    def step(self, n: int) -> None:
        """Advance ``n`` substeps holding the amplifier input (:func:`plant_run`).

        Parameters
        ----------
        n
            Number of substeps (≤ 0: nothing).
        """
        plant_run(self.state, self.params, int(n))

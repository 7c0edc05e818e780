"""The simulated plant: amplifier, Bouc–Wen hysteresis, piezo stage and contact environment.

Units are µm, µN, V, s and kg. With mass in kg and acceleration in µm/s², F = m·a holds
in µN unchanged (1 kg·µm/s² = 1 µN), so stiffness is in µN/µm (= N/m).

Stage, eq. (1) of the paper with the hysteresis written out::

    m·ẍ + b·ẋ + k·x = T_em·(u − h) − f_e − w,     m = m_stage + m_load(t)

where ``u`` is the piezo voltage (amplifier output), ``h`` the Bouc–Wen hysteresis
voltage, ``f_e`` the contact force and ``w`` the load's weight (only when
``load.gravity_axis``; +x then points against gravity).

Integrator
----------
Each control period is split into ``substeps`` substeps of length ``dt``. The linear
stage is advanced with its *exact* zero-order-hold discretization
``s⁺ = Φ·s + Γ·F`` (``s = [x, ẋ]``), Φ and Γ taken from the matrix exponential of the
augmented matrix ``[[A, B], [0, 0]]·dt`` (scaling-and-squaring Taylor series, numpy,
computed at setup and again whenever the moving mass has changed by more than 0.1 %).
The generalized force ``F`` is held over each substep; its nonlinear parts (contact,
hysteresis) are evaluated at the start of the substep (Bouc–Wen: Heun's method on the
voltage increment, its mean over the substep used), the amplifier output enters as its
exact mean over the substep. With every nonlinear part switched off the scheme is
exact for a piecewise-constant command; with them on it converges with ``substeps``
(tests/test_hal_sim.py checks both).
"""

from __future__ import annotations

import math

import numpy as np

from puncture_rt.config.sim import Embryo, LoadKind, SimPhysics

#: Standard gravity, µm/s² (9.80665 m/s²).
G_UM_S2: float = 9.80665e6
#: Speed below which the post-puncture friction is ramped linearly to zero, µm/s.
FRICTION_V_EPS_UM_S: float = 1.0
#: Relative change of the moving mass that triggers a new Φ, Γ.
MASS_RTOL: float = 1.0e-3


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series.

    Parameters
    ----------
    a
        Square matrix (small: 2×2 to 4×4 here).

    Returns
    -------
    numpy.ndarray
        ``exp(a)``, accurate to a few ulps for the well-scaled matrices used here.
    """
    a = np.asarray(a, dtype=float)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    a_s = a / (2.0 ** s)
    n = a.shape[0]
    result = np.eye(n)
    term = np.eye(n)
    for k in range(1, 30):
        term = term @ a_s / k
        result = result + term
        if float(np.max(np.abs(term))) < 1e-18 * float(np.max(np.abs(result))):
            break
    for _ in range(s):
        result = result @ result
    return result


def zoh(mass_kg: float, b: float, k: float, dt_s: float) -> tuple[float, float, float, float, float, float]:
    """Exact ZOH discretization of ``m·ẍ + b·ẋ + k·x = F``.

    Parameters
    ----------
    mass_kg
        Moving mass, kg.
    b
        Damping, µN·s/µm.
    k
        Stiffness, µN/µm.
    dt_s
        Step, s.

    Returns
    -------
    tuple of float
        ``(Φ00, Φ01, Φ10, Φ11, Γ0, Γ1)`` with ``x⁺ = Φ00·x + Φ01·v + Γ0·F`` and
        ``v⁺ = Φ10·x + Φ11·v + Γ1·F`` (x µm, v µm/s, F µN).
    """
    aug = np.zeros((3, 3))
    aug[0, 1] = 1.0
    aug[1, 0] = -k / mass_kg
    aug[1, 1] = -b / mass_kg
    aug[1, 2] = 1.0 / mass_kg
    e = expm(aug * dt_s)
    return (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]), float(e[0, 2]), float(e[1, 2]))


class Plant:
    """The simulated rig's mechanics, advanced in whole substeps.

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

    def __init__(self, phys: SimPhysics, *, out_min_V: float, out_max_V: float, gain: float, dt_s: float) -> None:
        self.phys = phys
        self.dt_s = float(dt_s)
        self._gain = float(gain)
        self._out_min_V = float(out_min_V)
        self._out_max_V = float(out_max_V)
        st = phys.stage
        self._k = st.k_uN_per_um
        self._b = st.b_uN_s_per_um
        self._T = st.T_em_uN_per_V
        self._m_stage_kg = st.mass_kg
        # amplifier
        amp = phys.amplifier
        self._amp_on = amp.enabled
        wa_dt = 2.0 * math.pi * amp.bandwidth_hz * self.dt_s
        self._amp_a = math.exp(-wa_dt)
        self._amp_mean_c = (1.0 - self._amp_a) / wa_dt if wa_dt > 0.0 else 1.0
        self._slew_step_V = amp.slew_V_per_s * self.dt_s
        # hysteresis
        bw = phys.hysteresis
        self._hyst_on = bw.enabled
        self._bw_A, self._bw_beta, self._bw_gamma = bw.A, bw.beta, bw.gamma
        # environment
        env = phys.environment
        self._embryo = isinstance(env, Embryo)
        self._ke, self._be, self._ne, self._xe = env.k_e, env.b_e, env.n, env.x_e_um
        if isinstance(env, Embryo):
            self._pf = env.puncture_force_uN
            self._pd = env.puncture_depth_min_um
            self._res = env.residual_fraction
            self._fric = env.friction_uN
        else:
            self._pf = self._pd = self._res = self._fric = 0.0
        # load
        ld = phys.load
        self._load_kind = ld.kind
        self._gravity = ld.gravity_axis
        self._mass_varies = ld.kind is LoadKind.INCREASING and ld.end_kg != ld.start_kg
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Return to rest at t = 0: x = v = u = h = 0, intact environment."""
        self.t_s = 0.0
        self.x_um = 0.0
        self.v_um_s = 0.0
        self.u_piezo_V = 0.0
        self.h_V = 0.0
        self._target_V = 0.0
        self.punctured = False
        self.puncture_t_s = math.nan
        self._m_used_kg = math.nan
        self._update_mass()
        self.f_contact_uN = self._contact(self.x_um, self.v_um_s)

    def _update_mass(self) -> None:
        m = self._m_stage_kg + self.phys.load.mass_at(self.t_s)
        if not (abs(m - self._m_used_kg) <= MASS_RTOL * m):
            self._m_used_kg = m
            self._zoh = zoh(m, self._b, self._k, self.dt_s)
            extra = m - self._m_stage_kg
            self._weight_uN = extra * G_UM_S2 if self._gravity else 0.0

    @property
    def mass_kg(self) -> float:
        """Moving mass the integrator currently uses, kg."""
        return self._m_used_kg

    def M_true(self) -> float:
        """The plant's true M = m/T_em at the current load, V·s²/µm (compare with M̃)."""
        return (self._m_stage_kg + self.phys.load.mass_at(self.t_s)) / self._T

    def _contact(self, x: float, v: float) -> float:
        """Contact force at (x, v) without latching a puncture, µN."""
        d = x - self._xe
        if d <= 0.0:
            return 0.0
        dn = d ** self._ne
        f = self._ke * dn + self._be * dn * v
        if f < 0.0:
            f = 0.0
        if self.punctured:
            f = self._res * f + self._fric * max(-1.0, min(1.0, v / FRICTION_V_EPS_UM_S))
        return f

    # ------------------------------------------------------------------ input
    def set_amp_input(self, daq_V: float) -> None:
        """Set the amplifier input, DAQ volts; the target output is gain·input, saturated.

        Parameters
        ----------
        daq_V
            Amplifier input, V (a NaN is treated as 0 V).
        """
        u = daq_V * self._gain
        if u != u:
            u = 0.0
        self._target_V = min(self._out_max_V, max(self._out_min_V, u))

    @property
    def u_target_V(self) -> float:
        """The amplifier's (saturated) target output, piezo V."""
        return self._target_V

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
        """Advance ``n`` substeps holding the amplifier input.

        Parameters
        ----------
        n
            Number of substeps (≤ 0: nothing).
        """
        if n <= 0:
            return
        if not self._mass_varies:
            self._run(n)
            return
        chunk = 16
        while n > 0:
            k = chunk if n > chunk else n
            self._update_mass()
            self._run(k)
            n -= k

    def _run(self, n: int) -> None:
        x = self.x_um
        v = self.v_um_s
        u = self.u_piezo_V
        h = self.h_V
        f = self.f_contact_uN
        tgt = self._target_V
        p00, p01, p10, p11, g0, g1 = self._zoh
        T = self._T
        w = self._weight_uN
        amp_on = self._amp_on
        a_amp = self._amp_a
        c_mean = self._amp_mean_c
        slew = self._slew_step_V
        hyst = self._hyst_on
        bw_a, bw_b, bw_g = self._bw_A, self._bw_beta, self._bw_gamma
        ke, be, ne, xe = self._ke, self._be, self._ne, self._xe
        embryo = self._embryo
        punctured = self.punctured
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
            x, v = p00 * x + p01 * v + g0 * F, p10 * x + p11 * v + g1 * F
            u = u1
            # contact at the new state (held over the next substep)
            d = x - xe
            if d > 0.0:
                dn = d ** ne
                f = ke * dn + be * dn * v
                if f < 0.0:
                    f = 0.0
                if embryo:
                    if punctured:
                        fr = v / FRICTION_V_EPS_UM_S
                        fr = 1.0 if fr > 1.0 else (-1.0 if fr < -1.0 else fr)
                        f = self._res * f + self._fric * fr
                    elif f >= self._pf and d >= self._pd:
                        punctured = True
                        self.punctured = True
                        self.puncture_t_s = self.t_s + (i + 1) * self.dt_s
                        fr = v / FRICTION_V_EPS_UM_S
                        fr = 1.0 if fr > 1.0 else (-1.0 if fr < -1.0 else fr)
                        f = self._res * f + self._fric * fr
            else:
                f = 0.0
        self.x_um = x
        self.v_um_s = v
        self.u_piezo_V = u
        self.h_V = h
        self.f_contact_uN = f
        self.t_s += n * self.dt_s

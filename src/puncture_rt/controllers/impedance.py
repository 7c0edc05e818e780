"""The intermediate variable z and its force-error filter (eqs. 9–12, 14)."""

from __future__ import annotations

import math

from puncture_rt.config.controller import Impedance


class ImpedanceFilter:
    """z = ė_p + Υ·e_p + e_fl (eq. 9) with ė_fl + Ω·e_fl = K_f·e_f (eq. 10).

    Root choice (docs/reading-decisions.md §2): Υ is the *small* root of λ² − B_d·λ + K_d = 0 and Ω
    the large one (eq. 14 with the lower sign for Υ). With the paper's gains Υ ≈ 1.667 s⁻¹
    and Ω ≈ 2.0e5 s⁻¹; the other assignment would feed back 2e5·ė_p, which a 10 kHz loop
    cannot realize.

    Eq. 10 is discretized exactly (zero-order hold on e_f over the last period, sampled
    at the current step): e_fl,k = a·e_fl,(k−1) + (1 − a)·(K_f/Ω)·e_f,k, a = exp(−Ω·Δt).
    Forward Euler would diverge here (Ω·Δt ≈ 20). ė_fl is then taken from eq. 10 itself,
    ė_fl = K_f·e_f − Ω·e_fl. ż(t−Δt) is the backward difference (z_(k−1) − z_(k−2))/Δt.

    With this z, ξ/m_d = ż + Ω·z (eq. 12, printed as "ξ̈ = ż + Ωz" in the paper).
    """

    __slots__ = ("_dt", "_inv_dt", "upsilon", "omega", "K_f", "_a", "_gain",
                 "e_fl", "e_fl_dot", "z", "z_prev", "z_dot_prev", "_started")

    def __init__(self, impedance: Impedance, dt_s: float) -> None:
        self._dt = dt_s
        self._inv_dt = 1.0 / dt_s
        self.e_fl = 0.0
        self.e_fl_dot = 0.0
        self.z = 0.0
        self.z_prev = 0.0
        self.z_dot_prev = 0.0
        self._started = False
        self.upsilon = self.omega = self.K_f = self._a = self._gain = 0.0
        self.set_impedance(impedance)

    def set_impedance(self, impedance: Impedance) -> None:
        """Change m_d, b_d, k_d, k_f (a phase change); the filter state carries over."""
        self.upsilon, self.omega = impedance.roots()
        self.K_f = impedance.k_f / impedance.m_d
        self._a = math.exp(-self.omega * self._dt)
        self._gain = (1.0 - self._a) * self.K_f / self.omega

    def update(self, e_p: float, e_p_dot: float, e_f: float) -> float:
        """Push e_p (µm), ė_p (µm/s), e_f (µN); return z (µm/s)."""
        if not self._started:
            self.e_fl = self.K_f / self.omega * e_f
        self.e_fl = self._a * self.e_fl + self._gain * e_f
        self.e_fl_dot = self.K_f * e_f - self.omega * self.e_fl
        z = e_p_dot + self.upsilon * e_p + self.e_fl
        if not self._started:
            self.z = self.z_prev = z
            self._started = True
        self.z_dot_prev = (self.z - self.z_prev) * self._inv_dt
        self.z_prev = self.z
        self.z = z
        return z

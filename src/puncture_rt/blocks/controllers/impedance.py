"""The intermediate variable z and its force-error filter (eqs. 9–12, 14).

The equation is the kernel :func:`zf_update`; :class:`ImpedanceFilter` is a thin wrapper
over its slot of the state and params containers.
"""

from __future__ import annotations

import math

from puncture_rt.config.controller import Impedance
from puncture_rt.blocks.controllers._view import PieceView, param_field, state_field
from puncture_rt.core.compile.jit import FloatBuf, njit

# state slot
_E_FL = 0
_E_FL_DOT = 1
_Z = 2
_Z_PREV = 3
_Z_DOT_PREV = 4
_STARTED = 5
ZF_STATE = 6
# params slot
_DT = 0
_INV_DT = 1
_UPSILON = 2
_OMEGA = 3
_K_F = 4
_A = 5
_GAIN = 6
ZF_PARAMS = 7
#: public indices into the slots, for the law kernels
ZF_E_FL_DOT = _E_FL_DOT
ZF_Z_PREV = _Z_PREV
ZF_Z_DOT_PREV = _Z_DOT_PREV
ZF_UPSILON = _UPSILON


@njit
def zf_update(st: FloatBuf, o: int, pr: FloatBuf, p: int, e_p: float, e_p_dot: float, e_f: float) -> float:
    """Push e_p (µm), ė_p (µm/s), e_f (µN); return z (µm/s) (eqs. 9, 10)."""
    started = st[o + _STARTED] != 0.0
    omega = pr[p + _OMEGA]
    K_f = pr[p + _K_F]
    e_fl = st[o + _E_FL]
    if not started:
        e_fl = K_f / omega * e_f
    e_fl = pr[p + _A] * e_fl + pr[p + _GAIN] * e_f
    st[o + _E_FL] = e_fl
    st[o + _E_FL_DOT] = K_f * e_f - omega * e_fl
    z = e_p_dot + pr[p + _UPSILON] * e_p + e_fl
    z_old = st[o + _Z]
    z_prev = st[o + _Z_PREV]
    if not started:
        z_old = z
        z_prev = z
        st[o + _STARTED] = 1.0
    st[o + _Z_DOT_PREV] = (z_old - z_prev) * pr[p + _INV_DT]
    st[o + _Z_PREV] = z_old
    st[o + _Z] = z
    return z


class ImpedanceFilter(PieceView):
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

    __slots__ = ()
    STATE_SIZE = ZF_STATE
    PARAMS_SIZE = ZF_PARAMS

    upsilon = param_field(_UPSILON, "Υ, 1/s (eq. 14).")
    omega = param_field(_OMEGA, "Ω, 1/s (eq. 14).")
    K_f = param_field(_K_F, "K_f = k_f/m_d.")
    e_fl = state_field(_E_FL, "e_fl, the filtered force error (eq. 10).")
    e_fl_dot = state_field(_E_FL_DOT, "ė_fl (eq. 10).")
    z = state_field(_Z, "z (eq. 9), µm/s.")
    z_prev = state_field(_Z_PREV, "z(t−Δt), µm/s.")
    z_dot_prev = state_field(_Z_DOT_PREV, "ż(t−Δt), µm/s².")

    def __init__(self, impedance: Impedance, dt_s: float,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        super().__init__(at)
        self._pr[self._p + _DT] = dt_s
        self._pr[self._p + _INV_DT] = 1.0 / dt_s
        self.set_impedance(impedance)

    def set_impedance(self, impedance: Impedance) -> None:
        """Change m_d, b_d, k_d, k_f (a phase change); the filter state carries over."""
        pr, p = self._pr, self._p
        upsilon, omega = impedance.roots()
        K_f = impedance.k_f / impedance.m_d
        a = math.exp(-omega * pr[p + _DT])
        pr[p + _UPSILON] = upsilon
        pr[p + _OMEGA] = omega
        pr[p + _K_F] = K_f
        pr[p + _A] = a
        pr[p + _GAIN] = (1.0 - a) * K_f / omega

    def update(self, e_p: float, e_p_dot: float, e_f: float) -> float:
        """Push e_p (µm), ė_p (µm/s), e_f (µN); return z (µm/s)."""
        return float(zf_update(self._st, self._o, self._pr, self._p, e_p, e_p_dot, e_f))

"""Sliding manifolds: the integral terminal sliding manifold (eq. 17 and [6]) and TDIC's.

The equations are the kernels :func:`sig`, :func:`sign`, :func:`itsm_update` and
:func:`impedance_manifold_update`; the classes are thin wrappers over their slots of
the state and params containers.
"""

from __future__ import annotations

import math

from puncture_rt.blocks.controllers._view import PieceView, param_field, state_field
from puncture_rt.core.compile.jit import FloatBuf, njit

#: ln of the largest float: a power whose logarithm exceeds this overflows
_LOG_MAX = 709.78


@njit
def sig(v: float, a: float) -> float:
    """sig(v)^a = |v|^a · sign(v); ±inf where the power overflows a float.

    Python's float ``**`` raises OverflowError instead of returning inf (compiled code
    returns inf); the guard on a·ln|v| makes both paths agree, so that a diverging state
    reaches the supervisor as a non-finite command, not a traceback. Since ln|v| < |v|,
    the logarithm is needed only when a·|v| exceeds the bound too (a cheap test first).
    For a = ½ (the reaching law's first term) the root is ``math.sqrt``: correctly
    rounded, like the power, at a fifth of its cost.

    Parameters
    ----------
    v
        The value.
    a
        The exponent, a ≥ 0 (every use: ρ, p, ½).
    """
    if v > 0.0:
        if a * v > _LOG_MAX and a * math.log(v) > _LOG_MAX:
            return math.inf
        return math.sqrt(v) if a == 0.5 else v**a
    if v < 0.0:
        w = -v
        if a * w > _LOG_MAX and a * math.log(w) > _LOG_MAX:
            return -math.inf
        return -(math.sqrt(w) if a == 0.5 else w**a)
    return 0.0


@njit
def sign(v: float) -> float:
    """sign(v) with sign(0) = 0, as a float."""
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


# manifold state slot (both manifolds)
_INTEGRAL = 0
_S = 1
_DRIVE = 2
MANIFOLD_STATE = 3
#: public index of the drive term, for the law kernels
MANIFOLD_DRIVE = _DRIVE
# ITSM params slot
_C1 = 0
_C2 = 1
_RHO = 2
_DT = 3
ITSM_PARAMS = 4


@njit
def itsm_update(st: FloatBuf, o: int, pr: FloatBuf, p: int, v: float) -> float:
    """Push v; return s = v + c1·∫(v + c2·sig(v)^ρ) dt; the drive c1·(v + c2·sig(v)^ρ) is stored."""
    inner = v + pr[p + _C2] * sig(v, pr[p + _RHO])
    integral = st[o + _INTEGRAL] + inner * pr[p + _DT]
    st[o + _INTEGRAL] = integral
    c1 = pr[p + _C1]
    st[o + _DRIVE] = c1 * inner
    s = v + c1 * integral
    st[o + _S] = s
    return s


class _Manifold(PieceView):
    __slots__ = ()
    STATE_SIZE = MANIFOLD_STATE

    integral = state_field(_INTEGRAL, "The manifold's integral.")
    s = state_field(_S, "The last s.")
    drive = state_field(_DRIVE, "The term the control law's Q subtracts.")

    def restart(self) -> None:
        """Zero the integral (a bumpless phase transfer)."""
        self._st[self._o + _INTEGRAL] = 0.0


class ItsmManifold(_Manifold):
    """s = v + c1·∫(v + c2·sig(v)^ρ) dt.

    With v = σ = z + z(t−Δt) this is the proposed manifold (eq. 17, where the paper
    prints p for ρ; docs/reading-decisions.md §3). With v = z it is the traditional ITSM of [6]
    used by ARTDIC and ARETDIC_I. The integral is a rectangle rule that includes the
    current sample.

    :meth:`update` returns s; :attr:`drive` is c1·v + c1·c2·sig(v)^ρ, the term the
    control law's Q subtracts (eq. 20).
    """

    __slots__ = ()
    PARAMS_SIZE = ITSM_PARAMS

    c1 = param_field(_C1, "c1.")
    c2 = param_field(_C2, "c2.")
    rho = param_field(_RHO, "ρ.")

    def __init__(self, *, c1: float, c2: float, rho: float, dt_s: float,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        super().__init__(at)
        pr, p = self._pr, self._p
        pr[p + _C1] = c1
        pr[p + _C2] = c2
        pr[p + _RHO] = rho
        pr[p + _DT] = dt_s

    def restart(self) -> None:
        """Zero the integral (a bumpless phase transfer): the next s is v alone.

        The integral holds the history of the previous phase's objective; kept across a
        change of impedance it demands z = −c1·∫ from the new objective, which the slow
        position dynamics (Υ ≈ 0.44 s⁻¹ for the embryo's impedance) turn into a drift.
        """
        super().restart()

    def update(self, v: float) -> float:
        """Push v; return s."""
        return float(itsm_update(self._st, self._o, self._pr, self._p, v))


# impedance manifold params slot
_INV_MD = 0
_B_D = 1
_K_D = 2
_K_F = 3
_IDT = 4
IMP_MANIFOLD_PARAMS = 5


@njit
def impedance_manifold_update(st: FloatBuf, o: int, pr: FloatBuf, p: int,
                              e_p: float, e_p_dot: float, e_f: float) -> float:
    """Push e_p, ė_p, e_f; return s = ė_p + m_d⁻¹·∫(b_d·ė_p + k_d·e_p + k_f·e_f) dt."""
    d = pr[p + _INV_MD] * (pr[p + _B_D] * e_p_dot + pr[p + _K_D] * e_p + pr[p + _K_F] * e_f)
    integral = st[o + _INTEGRAL] + d * pr[p + _IDT]
    st[o + _INTEGRAL] = integral
    st[o + _DRIVE] = d
    s = e_p_dot + integral
    st[o + _S] = s
    return s


class ImpedanceManifold(_Manifold):
    """TDIC's manifold: s = ė_p + m_d⁻¹·∫(b_d·ė_p + k_d·e_p + k_f·e_f) dt (docs/reading-decisions.md §3).

    Setting ṡ = −k̂·sign(s) reproduces eq. 29. :attr:`drive` is
    m_d⁻¹·(b_d·ė_p + k_d·e_p + k_f·e_f), the term eq. 29 subtracts from ẍ_d.
    """

    __slots__ = ()
    PARAMS_SIZE = IMP_MANIFOLD_PARAMS

    b_d = param_field(_B_D, "b_d.")
    k_d = param_field(_K_D, "k_d.")
    k_f = param_field(_K_F, "k_f.")

    def __init__(self, *, m_d: float, b_d: float, k_d: float, k_f: float, dt_s: float,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        super().__init__(at)
        self._pr[self._p + _IDT] = dt_s
        self.set_impedance(m_d=m_d, b_d=b_d, k_d=k_d, k_f=k_f)

    def set_impedance(self, *, m_d: float, b_d: float, k_d: float, k_f: float) -> None:
        """Change the impedance parameters; the integral carries over."""
        pr, p = self._pr, self._p
        pr[p + _INV_MD] = 1.0 / m_d
        pr[p + _B_D] = b_d
        pr[p + _K_D] = k_d
        pr[p + _K_F] = k_f

    def restart(self) -> None:
        """Zero the integral (a bumpless phase transfer): the next s is ė_p plus one step."""
        super().restart()

    def update(self, e_p: float, e_p_dot: float, e_f: float) -> float:
        """Push e_p (µm), ė_p (µm/s), e_f (µN); return s (µm/s)."""
        return float(impedance_manifold_update(self._st, self._o, self._pr, self._p, e_p, e_p_dot, e_f))

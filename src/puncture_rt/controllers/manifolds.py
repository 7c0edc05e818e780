"""Sliding manifolds: the integral terminal sliding manifold (eq. 17 and [6]) and TDIC's."""

from __future__ import annotations

import math


def sig(v: float, a: float) -> float:
    """sig(v)^a = |v|^a · sign(v); ±inf where the power overflows a float.

    Python's float ``**`` raises OverflowError instead of returning inf; a diverging
    state must reach the supervisor as a non-finite command, not end the run with a
    traceback.
    """
    try:
        if v > 0.0:
            return v**a
        if v < 0.0:
            return -((-v) ** a)
    except OverflowError:
        return math.inf if v > 0.0 else -math.inf
    return 0.0


def sign(v: float) -> float:
    """sign(v) with sign(0) = 0."""
    return (v > 0.0) - (v < 0.0)


class ItsmManifold:
    """s = v + c1·∫(v + c2·sig(v)^ρ) dt.

    With v = σ = z + z(t−Δt) this is the proposed manifold (eq. 17, where the paper
    prints p for ρ; docs/reading-decisions.md §3). With v = z it is the traditional ITSM of [6]
    used by ARTDIC and ARETDIC_I. The integral is a rectangle rule that includes the
    current sample.

    :meth:`update` returns s; :attr:`drive` is c1·v + c1·c2·sig(v)^ρ, the term the
    control law's Q subtracts (eq. 20).
    """

    __slots__ = ("c1", "c2", "rho", "_dt", "integral", "s", "drive")

    def __init__(self, *, c1: float, c2: float, rho: float, dt_s: float) -> None:
        self.c1 = c1
        self.c2 = c2
        self.rho = rho
        self._dt = dt_s
        self.integral = 0.0
        self.s = 0.0
        self.drive = 0.0

    def restart(self) -> None:
        """Zero the integral (a bumpless phase transfer): the next s is v alone.

        The integral holds the history of the previous phase's objective; kept across a
        change of impedance it demands z = −c1·∫ from the new objective, which the slow
        position dynamics (Υ ≈ 0.44 s⁻¹ for the embryo's impedance) turn into a drift.
        """
        self.integral = 0.0

    def update(self, v: float) -> float:
        """Push v; return s."""
        inner = v + self.c2 * sig(v, self.rho)
        self.integral += inner * self._dt
        self.drive = self.c1 * inner
        s = v + self.c1 * self.integral
        self.s = s
        return s


class ImpedanceManifold:
    """TDIC's manifold: s = ė_p + m_d⁻¹·∫(b_d·ė_p + k_d·e_p + k_f·e_f) dt (docs/reading-decisions.md §3).

    Setting ṡ = −k̂·sign(s) reproduces eq. 29. :attr:`drive` is
    m_d⁻¹·(b_d·ė_p + k_d·e_p + k_f·e_f), the term eq. 29 subtracts from ẍ_d.
    """

    __slots__ = ("_inv_md", "b_d", "k_d", "k_f", "_dt", "integral", "s", "drive")

    def __init__(self, *, m_d: float, b_d: float, k_d: float, k_f: float, dt_s: float) -> None:
        self._dt = dt_s
        self.integral = 0.0
        self.s = 0.0
        self.drive = 0.0
        self._inv_md = self.b_d = self.k_d = self.k_f = math.nan
        self.set_impedance(m_d=m_d, b_d=b_d, k_d=k_d, k_f=k_f)

    def set_impedance(self, *, m_d: float, b_d: float, k_d: float, k_f: float) -> None:
        """Change the impedance parameters; the integral carries over."""
        self._inv_md = 1.0 / m_d
        self.b_d = b_d
        self.k_d = k_d
        self.k_f = k_f

    def restart(self) -> None:
        """Zero the integral (a bumpless phase transfer): the next s is ė_p plus one step."""
        self.integral = 0.0

    def update(self, e_p: float, e_p_dot: float, e_f: float) -> float:
        """Push e_p (µm), ė_p (µm/s), e_f (µN); return s (µm/s)."""
        d = self._inv_md * (self.b_d * e_p_dot + self.k_d * e_p + self.k_f * e_f)
        self.integral += d * self._dt
        self.drive = d
        s = e_p_dot + self.integral
        self.s = s
        return s

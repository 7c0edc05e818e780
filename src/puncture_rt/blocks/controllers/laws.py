"""The four controllers of the paper, each composed from the shared pieces.

=============  ============  =======================  ===============  =========
controller     TDE           manifold variable        ż(t−Δt) in Q     equation
=============  ============  =======================  ===============  =========
``tdic``       plain (α=0)   impedance, ṡ = −k̂sign s   no               29
``artdic``     plain (α=0)   z (traditional ITSM)      no               30
``aretdic_i``  enhanced (α)  z (traditional ITSM)      no               31
``aretdic``    enhanced (α)  σ = z + z(t−Δt) (eq. 17)  yes              24, 26
=============  ============  =======================  ===============  =========

The laws themselves are the kernels of :mod:`puncture_rt.blocks.controllers.kernel` (chosen by
the class's :attr:`~Controller.law` code); the classes build the pieces onto the
controller's containers. Reading decisions are listed in ``docs/controllers.md``.
"""

from __future__ import annotations

from puncture_rt.config.controller import ControllerName, Gains, Impedance
from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.blocks.controllers.impedance import ImpedanceFilter
from puncture_rt.blocks.controllers.kernel import (LAW_ARETDIC, LAW_ARETDIC_I, LAW_ARETDIC_NOZDOT, LAW_ARTDIC, LAW_TDIC,
                                            P_IMP, P_ITSM, P_REACH, P_ZF, S_MANIFOLD, S_REACH, S_ZF)
from puncture_rt.blocks.controllers.manifolds import ImpedanceManifold, ItsmManifold
from puncture_rt.blocks.controllers.reaching import SuperTwistingReachingLaw


class TDIC(Controller):
    """Eq. 29: u = −M̃·Ĥ + M̃·(ẍ_d − m_d⁻¹(b_d·ė_p + k_d·e_p + k_f·e_f)) − M̃·k̂·sign(s).

    "ẋ(t−Δt)" in eq. 29 is read as ẍ(t−Δt); the manifold is the impedance model,
    s = ė_p + m_d⁻¹∫(b_d·ė_p + k_d·e_p + k_f·e_f), with ṡ = −k̂·sign(s).
    """

    name = ControllerName.TDIC
    uses_alpha = False
    law = LAW_TDIC

    def _build_law(self, impedance: Impedance) -> None:
        self.manifold = ImpedanceManifold(m_d=impedance.m_d, b_d=impedance.b_d, k_d=impedance.k_d,
                                          k_f=impedance.k_f, dt_s=self.gains.dt_s,
                                          at=(self.state, S_MANIFOLD, self.params, P_IMP))

    def _set_impedance(self, impedance: Impedance) -> None:
        self.manifold.set_impedance(m_d=impedance.m_d, b_d=impedance.b_d, k_d=impedance.k_d, k_f=impedance.k_f)

    def _restart(self) -> None:
        self.manifold.restart()


class _ZController(Controller):
    """Shared composition of the z-based controllers: z filter, ITSM, super-twisting law."""

    # which manifold variable (v = z, or σ = z + z(t−Δt) of eq. 17) and whether Q has
    # −ż(t−Δt) (eq. 20) follow from the law code (kernel.controller_step)

    def _build_law(self, impedance: Impedance) -> None:
        g = self.gains
        dt = g.dt_s
        st, pr = self.state, self.params
        self.zf = ImpedanceFilter(impedance, dt, at=(st, S_ZF, pr, P_ZF))
        self.manifold = ItsmManifold(c1=g.c1, c2=g.c2, rho=g.rho, dt_s=dt, at=(st, S_MANIFOLD, pr, P_ITSM))
        self.reach = SuperTwistingReachingLaw(k1=g.k1, k2=g.k2, k3=g.k3, p=g.p, dt_s=dt,
                                              at=(st, S_REACH, pr, P_REACH))

    def _set_impedance(self, impedance: Impedance) -> None:
        self.zf.set_impedance(impedance)

    def _restart(self) -> None:
        self.manifold.restart()


class ARTDIC(_ZController):
    """Eq. 30: plain TDE, traditional ITSM on z, FSTA reaching law, adaptive gain.

    The garbled brackets of eq. 30 are read with every Q term scaled by M̃, "ė_f" as
    ė_fl, and the reaching-law exponent p (eq. 18) where eq. 30 prints ρ. α is not used.
    """

    name = ControllerName.ARTDIC
    uses_alpha = False
    law = LAW_ARTDIC


class ARETDIC_I(_ZController):  # noqa: N801 - the paper's name
    """Eq. 31: ARTDIC with the enhanced estimate −(1+α)·M̃·Ĥ + α·M̃·Ĥ(t−Δt)."""

    name = ControllerName.ARETDIC_I
    law = LAW_ARETDIC_I


class ARETDIC(_ZController):
    """Eqs. 24 and 26: u = −M̃(Ĥ + αΞ(t−Δt)) + M̃·Q − M̃·k̂·sign(s), σ = z + z(t−Δt).

    Q = ẍ_d − Υė_p − ė_fl − ż(t−Δt) − c1σ − c1c2·sig(σ)^ρ − k1·sig(s)^½ − k2·sig(s)^p
    − (k3/2)∫sign(s).
    """

    name = ControllerName.ARETDIC
    law = LAW_ARETDIC


class ARETDIC_NoZdot(ARETDIC):  # noqa: N801
    """**Not in the paper.** ARETDIC with the −ż(t−Δt) term of Q removed; everything else as eq. 24/26.

    docs/reading-decisions.md §3 offers the term as the suspect for ARETDIC's high-frequency limit
    cycle. With σ = z + z(t−Δt), the closed loop then imposes ż_k ≈ −ż_(k−1) + ..., a
    mode at Nyquist that σ (zero at Nyquist) cannot see. Dropping the term removes that
    recursion, and ṡ then no longer equals the reaching law exactly. The evidence is in
    docs/controllers.md and ``scripts/study_aretdic.py``.
    """

    name = ControllerName.ARETDIC_NOZDOT
    law = LAW_ARETDIC_NOZDOT


_REGISTRY: dict[ControllerName, type[Controller]] = {
    c.name: c for c in (TDIC, ARTDIC, ARETDIC_I, ARETDIC, ARETDIC_NoZdot)
}


def make_controller(name: ControllerName | str, gains: Gains, impedance: Impedance) -> Controller:
    """Build a controller by its config name (``tdic``, ``artdic``, ``aretdic_i``, ``aretdic``)."""
    return _REGISTRY[ControllerName(name)](gains, impedance)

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

from puncture_rt.config import laws as registry
from puncture_rt.config._base import Model
from puncture_rt.config.controller import ControllerName, Gains, Impedance
from puncture_rt.blocks.controllers.adaptive import ADAPT_CODES, AdaptiveGain
from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.blocks.controllers.filters import Differentiator
from puncture_rt.blocks.controllers.impedance import ImpedanceFilter
from puncture_rt.blocks.controllers.kernel import (LAW_ARETDIC, LAW_ARETDIC_I, LAW_ARETDIC_NOZDOT, LAW_ARTDIC, LAW_TDIC,
                                            OUT_K_HAT, P_DIFF, P_GAIN, P_IMP, P_ITSM, P_M, P_REACH, P_TDE, P_ZF,
                                            PARAMS_SIZE, S_DIFF, S_GAIN, S_MANIFOLD, S_REACH, S_TDE, S_ZF, STATE_SIZE,
                                            controller_applied, controller_step)
from puncture_rt.blocks.controllers.manifolds import ImpedanceManifold, ItsmManifold
from puncture_rt.blocks.controllers.reaching import SuperTwistingReachingLaw
from puncture_rt.blocks.controllers.tde import TimeDelayEstimator


class TdcController(Controller):
    """The paper's skeleton: differentiator → TDE → adaptive gain → u = M̃(Q − Ĥ − k̂·sign s) (eqs. 24, 26, 29–31).

    Its kernels are :func:`~puncture_rt.blocks.controllers.kernel.controller_step` and
    ``controller_applied``, one kernel for the five laws, chosen by the law code.
    """

    state_size = STATE_SIZE
    params_size = PARAMS_SIZE
    step_kernel = controller_step
    applied_kernel = controller_applied
    uses_alpha: bool = True

    def _build_law(self, impedance: Impedance) -> None:
        gains = self.gains
        st, pr = self.state, self.params
        dt = gains.dt_s
        pr[P_M] = gains.M_tilde
        self.diff = Differentiator(dt, velocity=gains.velocity_filter, accel=gains.accel_filter,
                                   at=(st, S_DIFF, pr, P_DIFF))
        self.tde = TimeDelayEstimator(
            gains.M_tilde, gains.alpha if self.uses_alpha else 0.0, accel_filter=gains.accel_filter, dt_s=dt,
            at=(st, S_TDE, pr, P_TDE))
        self.gain = AdaptiveGain(gamma=gains.gamma, mu=gains.mu, k_m=gains.k_m, k0=gains.k_hat_initial, dt_s=dt,
                                 mode=ADAPT_CODES[gains.adaptation.value], k_max=gains.k_max,
                                 leak_per_s=gains.leakage_per_s, at=(st, S_GAIN, pr, P_GAIN))
        self._build_objective(impedance)
        st[OUT_K_HAT] = self.gain.k_hat

    def _start(self, u_V: float) -> None:
        """START: integrators zero, k̂ = k̂(0), histories primed from the first sample and ``u_V`` (TDE's u(t−Δt), eq. 16)."""
        self.tde.applied(u_V)

    def on_gap(self, missed: int) -> None:
        """Gap policy: the next :meth:`step` follows ``missed`` skipped periods.

        The equations assume a constant Δt. Across a gap the finite differences of
        eq. 16 would mix samples (missed + 1)·Δt apart, and TDE would read the jump as a
        huge ẍ(t−Δt), so Ĥ (and u) would spike. Instead:

        * the derivative histories are re-primed: the differences restart from the
          first sample measured after the gap (a sensor's transport delay of one sample
          is allowed for); the velocity is held until then and ẍ until three samples
          Δt apart exist again (:meth:`Differentiator.reprime`);
        * Ĥ is held (Ξ = 0) over the same samples (:meth:`TimeDelayEstimator.hold`);
        * u stays continuous: it is computed as usual from the held estimates, so only
          the measured errors (e_p, e_f) move it, never a derivative of the gap.

        Integrators advance by Δt, as at every step. TDE, the differentiator, k̂ and the
        reaching law's ω describe the plant and carry over a bumpless impedance change.

        Parameters
        ----------
        missed
            Periods skipped just before this step (≥ 1).
        """
        self.diff.reprime()
        self.tde.hold(self.diff.gap_samples)

    def _build_objective(self, impedance: Impedance) -> None:
        """Build the law's manifold pieces as views onto their slots."""
        raise NotImplementedError



class TDIC(TdcController):
    """Eq. 29: u = −M̃·Ĥ + M̃·(ẍ_d − m_d⁻¹(b_d·ė_p + k_d·e_p + k_f·e_f)) − M̃·k̂·sign(s).

    "ẋ(t−Δt)" in eq. 29 is read as ẍ(t−Δt); the manifold is the impedance model,
    s = ė_p + m_d⁻¹∫(b_d·ė_p + k_d·e_p + k_f·e_f), with ṡ = −k̂·sign(s).
    """

    name = ControllerName.TDIC.value
    uses_alpha = False
    law = LAW_TDIC

    def _build_objective(self, impedance: Impedance) -> None:
        self.manifold = ImpedanceManifold(m_d=impedance.m_d, b_d=impedance.b_d, k_d=impedance.k_d,
                                          k_f=impedance.k_f, dt_s=self.gains.dt_s,
                                          at=(self.state, S_MANIFOLD, self.params, P_IMP))

    def _set_impedance(self, impedance: Impedance) -> None:
        self.manifold.set_impedance(m_d=impedance.m_d, b_d=impedance.b_d, k_d=impedance.k_d, k_f=impedance.k_f)

    def _restart(self) -> None:
        self.manifold.restart()


class _ZController(TdcController):
    """Shared composition of the z-based controllers: z filter, ITSM, super-twisting law."""

    # which manifold variable (v = z, or σ = z + z(t−Δt) of eq. 17) and whether Q has
    # −ż(t−Δt) (eq. 20) follow from the law code (kernel.controller_step)

    def _build_objective(self, impedance: Impedance) -> None:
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

    name = ControllerName.ARTDIC.value
    uses_alpha = False
    law = LAW_ARTDIC


class ARETDIC_I(_ZController):  # noqa: N801 - the paper's name
    """Eq. 31: ARTDIC with the enhanced estimate −(1+α)·M̃·Ĥ + α·M̃·Ĥ(t−Δt)."""

    name = ControllerName.ARETDIC_I.value
    law = LAW_ARETDIC_I


class ARETDIC(_ZController):
    """Eqs. 24 and 26: u = −M̃(Ĥ + αΞ(t−Δt)) + M̃·Q − M̃·k̂·sign(s), σ = z + z(t−Δt).

    Q = ẍ_d − Υė_p − ė_fl − ż(t−Δt) − c1σ − c1c2·sig(σ)^ρ − k1·sig(s)^½ − k2·sig(s)^p
    − (k3/2)∫sign(s).
    """

    name = ControllerName.ARETDIC.value
    law = LAW_ARETDIC


class ARETDIC_NoZdot(ARETDIC):  # noqa: N801
    """**Not in the paper.** ARETDIC with the −ż(t−Δt) term of Q removed; everything else as eq. 24/26.

    docs/reading-decisions.md §3 offers the term as the suspect for ARETDIC's high-frequency limit
    cycle. With σ = z + z(t−Δt), the closed loop then imposes ż_k ≈ −ż_(k−1) + ..., a
    mode at Nyquist that σ (zero at Nyquist) cannot see. Dropping the term removes that
    recursion, and ṡ then no longer equals the reaching law exactly. The evidence is in
    docs/controllers.md and ``scripts/study_aretdic.py``.
    """

    name = ControllerName.ARETDIC_NOZDOT.value
    law = LAW_ARETDIC_NOZDOT


_SIGNALS = {
    "s": "sliding variable s (eq. 17; TDIC: the impedance manifold), µm/s",
    "sigma": "σ = z + z(t−Δt) for aretdic/aretdic_nozdot, z for artdic/aretdic_i, ė_p for tdic, µm/s",
    "k_hat": "adaptive gain k̂ (eq. 27), µm/s²",
    "h_hat": "TDE estimate Ĥ (eq. 16), µm/s²",
    "xi": "Ξ(t−Δt) = Ĥ − Ĥ(t−Δt) (eq. 23), µm/s²",
}
_GAINS_Z = ("gains.M_tilde", "gains.c1", "gains.c2", "gains.rho", "gains.k1", "gains.k2", "gains.k3", "gains.k_m",
            "gains.gamma", "gains.mu")
_IMPEDANCE = ("impedance.k_d", "impedance.b_d", "impedance.m_d")


def _law(cls: type[TdcController], summary: str, tuning: tuple[str, ...], color: str,
         reproduction: bool = True) -> registry.Law:
    return registry.register(registry.Law(name=cls.name, summary=summary, controller=cls, signals=_SIGNALS,
                                          tuning=tuning, reproduction=reproduction, color=color))


_law(TDIC, "time-delay impedance control (eq. 29)",
     ("gains.M_tilde", "gains.k_m", "gains.gamma", "gains.mu", *_IMPEDANCE), "tab:gray")
_law(ARTDIC, "adaptive robust TDIC: ITSM on z, FSTA reaching law (eq. 30)", (*_GAINS_Z, *_IMPEDANCE), "tab:blue")
_law(ARETDIC_I, "ARTDIC with the enhanced TDE estimate (eq. 31)", (*_GAINS_Z, *_IMPEDANCE, "gains.alpha"),
     "tab:green")
_law(ARETDIC, "the paper's ARETDIC: enhanced TDE, ITSM on σ = z + z(t−Δt) (eqs. 24, 26)",
     (*_GAINS_Z, *_IMPEDANCE, "gains.alpha"), "tab:red")
_law(ARETDIC_NoZdot, "not the paper's: ARETDIC without the −ż(t−Δt) term of Q (docs/controllers.md)",
     (*_GAINS_Z, *_IMPEDANCE, "gains.alpha"), "tab:purple")


def make_controller(name: ControllerName | str, gains: Gains, impedance: Impedance,
                    params: Model | None = None) -> Controller:
    """Build the registered law ``name``'s controller (``tdic``, ``artdic``, ``aretdic_i``, ``aretdic``, ``pid``, a plugin's).

    ``params`` are the law's own parameters (``[controllers.<name>]``); None: its model's defaults.
    """
    law = registry.get(name)
    if params is None:
        params = law.default_params()
    ctl: Controller = law.controller(gains, impedance, params)
    return ctl

"""The one step interface shared by the four controllers, and the control-law skeleton.

Every controller computes (eqs. 24, 26, 29–31)

    u = M̃·(Q − (Ĥ + α·Ξ(t−Δt)) − k̂·sign(s))

and differs only in how s and Q come from the errors (its manifold and reaching law).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

from puncture_rt.config.controller import ControllerName, Gains, Impedance
from puncture_rt.controllers.adaptive import AdaptiveGain
from puncture_rt.controllers.filters import Differentiator
from puncture_rt.controllers.manifolds import sign
from puncture_rt.controllers.tde import TimeDelayEstimator


@dataclass(slots=True)
class ControlOutput:
    """What one step returns; one instance per controller, overwritten every step.

    Attributes
    ----------
    u_V
        Command before limits, piezo V.
    s
        Sliding variable.
    sigma
        σ = z + z(t−Δt) for ARETDIC, z for ARTDIC/ARETDIC_I, ė_p for TDIC.
    k_hat
        Adaptive gain k̂ (eq. 27), µm/s².
    H_hat
        TDE estimate Ĥ (eq. 16), µm/s².
    Xi
        Ξ(t−Δt) = Ĥ − Ĥ(t−Δt) (eq. 23), µm/s².
    """

    u_V: float = 0.0
    s: float = 0.0
    sigma: float = 0.0
    k_hat: float = 0.0
    H_hat: float = 0.0
    Xi: float = 0.0


class Controller(ABC):
    """A time-delay impedance controller. Pure computation: no I/O, no allocation per step.

    Parameters
    ----------
    gains
        Control parameters (section IV-C).
    impedance
        Initial target impedance (eq. 2).
    """

    name: ClassVar[ControllerName]
    uses_alpha: ClassVar[bool] = True

    def __init__(self, gains: Gains, impedance: Impedance) -> None:
        self.gains = gains
        self.impedance = impedance
        dt = gains.dt_s
        self._M = gains.M_tilde
        self.diff = Differentiator(dt, velocity=gains.velocity_filter, accel=gains.accel_filter)
        self.tde = TimeDelayEstimator(
            gains.M_tilde, gains.alpha if self.uses_alpha else 0.0, accel_filter=gains.accel_filter, dt_s=dt
        )
        self.gain = AdaptiveGain(gamma=gains.gamma, mu=gains.mu, k_m=gains.k_m, k0=gains.k_hat_initial, dt_s=dt)
        self.out = ControlOutput(k_hat=self.gain.k_hat)
        self.active = False

    # ------------------------------------------------------------------ lifecycle hooks
    def on_activate(self, u_V: float) -> None:
        """Lifecycle hook (START): begin from the state of a newly built controller.

        Integrators (manifold, reaching law) are zero, k̂ = k̂(0) (k_m unless
        ``gains.k_hat0``), and the derivative, z and TDE histories are primed: from the
        first sample of the run, and from ``u_V``, the voltage applied now (the
        TDE's u(t−Δt), eq. 16). The state is rebuilt by the constructors themselves, so
        any state a controller adds is reset too; :attr:`out` keeps its identity.

        Parameters
        ----------
        u_V
            Voltage at the plant when the controller takes over (the safe voltage), V.
        """
        out = self.out
        type(self).__init__(self, self.gains, self.impedance)
        fresh = self.out
        out.u_V, out.s, out.sigma, out.k_hat, out.H_hat, out.Xi = (
            fresh.u_V, fresh.s, fresh.sigma, fresh.k_hat, fresh.H_hat, fresh.Xi)
        self.out = out
        self.tde.applied(u_V)
        self.active = True

    def on_deactivate(self) -> None:
        """Lifecycle hook (STOP, fault): the controller no longer commands the output.

        Its state is kept for inspection; the next :meth:`on_activate` starts afresh.
        """
        self.active = False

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

        Integrators advance by Δt, as at every step. Called by the loop body before
        :meth:`step` when ``loop.gap_policy = "hold"``.

        Parameters
        ----------
        missed
            Periods skipped just before this step (≥ 1).
        """
        self.diff.reprime()
        self.tde.hold(self.diff.gap_samples)

    def set_impedance(self, impedance: Impedance, *, bumpless: bool = False) -> None:
        """Change the target impedance at a phase boundary.

        ``bumpless=False`` carries every state over (the paper). ``bumpless=True`` also
        restarts the objective's states (:meth:`_restart`); TDE, the differentiator, k̂
        and the reaching law's ω, which describe the plant, carry over either way.
        """
        self.impedance = impedance
        self._set_impedance(impedance)
        if bumpless:
            self._restart()

    def applied(self, u_V: float) -> None:
        """Feed back the voltage that reached the plant (after limits); TDE uses it next step."""
        self.tde.applied(u_V)

    def step(self, x_um: float, f_uN: float, xd_um: float, xd_dot: float, xd_ddot: float,
             fd_uN: float) -> ControlOutput:
        """One control step.

        Parameters
        ----------
        x_um, f_uN
            Measured position (µm) and force (µN).
        xd_um, xd_dot, xd_ddot
            Desired position (µm), velocity (µm/s), acceleration (µm/s²).
        fd_uN
            Desired force, µN.

        Returns
        -------
        ControlOutput
            The command u (V) and internal signals (the same object every step).
        """
        e_p = x_um - xd_um
        e_f = f_uN - fd_uN
        v, a_prev = self.diff.update(x_um)
        e_p_dot = v - xd_dot
        comp = self.tde.update(a_prev)
        q, s, sig_ = self._law(e_p, e_p_dot, e_f, xd_ddot)
        k = self.gain.update(s)
        u = self._M * (q - comp - k * sign(s))
        self.tde.applied(u)  # until the loop reports what was really applied
        out = self.out
        out.u_V = u
        out.s = s
        out.sigma = sig_
        out.k_hat = k
        out.H_hat = self.tde.H_hat
        out.Xi = self.tde.Xi
        return out

    @abstractmethod
    def _law(self, e_p: float, e_p_dot: float, e_f: float, xd_ddot: float) -> tuple[float, float, float]:
        """Return (Q, s, σ-like signal) for this step, Q in µm/s²."""

    @abstractmethod
    def _set_impedance(self, impedance: Impedance) -> None:
        """Push new impedance parameters into the manifold pieces."""

    @abstractmethod
    def _restart(self) -> None:
        """Restart the manifold pieces from the next measurement (bumpless transfer)."""

"""The one step interface shared by the four controllers.

Every controller computes (eqs. 24, 26, 29–31)

    u = M̃·(Q − (Ĥ + α·Ξ(t−Δt)) − k̂·sign(s))

and differs only in how s and Q come from the errors (its manifold and reaching law).
The equations are kernels (:mod:`puncture_rt.blocks.controllers.kernel`) over the controller's
one state and one params container; a step is one call of
:func:`~puncture_rt.blocks.controllers.kernel.controller_step`.
"""

from __future__ import annotations

import operator
from abc import ABC, abstractmethod
from collections.abc import Callable
from functools import partial
from dataclasses import dataclass
from typing import Any, ClassVar

from puncture_rt.core.compile import jit
from puncture_rt.config.controller import ControllerName, Gains, Impedance
from puncture_rt.blocks.controllers.adaptive import ADAPT_CODES, AdaptiveGain
from puncture_rt.blocks.controllers.filters import Differentiator
from puncture_rt.blocks.controllers.kernel import (N_OUT, OUT_K_HAT, P_DIFF, P_GAIN, P_LAW, P_M, P_TDE, PARAMS_SIZE,
                                            S_DIFF, S_GAIN, S_TDE, STATE_SIZE, step_entry)
from puncture_rt.blocks.controllers.tde import TimeDelayEstimator
from puncture_rt.core.compile.jit import FloatBuf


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
    """A time-delay impedance controller. Pure computation: no I/O; per step one kernel call and one small list.

    Parameters
    ----------
    gains
        Control parameters (section IV-C).
    impedance
        Initial target impedance (eq. 2).
    """

    name: ClassVar[ControllerName]
    uses_alpha: ClassVar[bool] = True
    #: the law's code in ``params[P_LAW]`` (:mod:`puncture_rt.blocks.controllers.kernel`)
    law: ClassVar[int]

    def __init__(self, gains: Gains, impedance: Impedance) -> None:
        self.gains = gains
        self.impedance = impedance
        #: the controller's whole state, one flat float container (outputs at ``OUT_*``)
        self.state: FloatBuf = jit.zeros(STATE_SIZE)
        #: the controller's parameters, one flat float container
        self.params: FloatBuf = jit.zeros(PARAMS_SIZE)
        self.out = ControlOutput()
        self.active = False
        self._step, self._applied = step_entry()
        # the outputs as a list in one C call: a view's tolist() (compiled), a slice (interpreted)
        self._head: Callable[[], Any] = (
            self.state[:N_OUT].tolist if jit.ENABLED else partial(operator.getitem, self.state, slice(0, N_OUT)))
        self._build()

    def _build(self) -> None:
        """(Re)write both containers as for a newly built controller, in place.

        The piece wrappers are rebuilt as views onto their slots; the container
        objects and :attr:`out` keep their identity (the loop holds references to them).
        """
        gains = self.gains
        st, pr = self.state, self.params
        for i in range(len(st)):
            st[i] = 0.0
        for i in range(len(pr)):
            pr[i] = 0.0
        dt = gains.dt_s
        pr[P_LAW] = float(self.law)
        pr[P_M] = gains.M_tilde
        self.diff = Differentiator(dt, velocity=gains.velocity_filter, accel=gains.accel_filter,
                                   at=(st, S_DIFF, pr, P_DIFF))
        self.tde = TimeDelayEstimator(
            gains.M_tilde, gains.alpha if self.uses_alpha else 0.0, accel_filter=gains.accel_filter, dt_s=dt,
            at=(st, S_TDE, pr, P_TDE))
        self.gain = AdaptiveGain(gamma=gains.gamma, mu=gains.mu, k_m=gains.k_m, k0=gains.k_hat_initial, dt_s=dt,
                                 mode=ADAPT_CODES[gains.adaptation.value], k_max=gains.k_max,
                                 leak_per_s=gains.leakage_per_s, at=(st, S_GAIN, pr, P_GAIN))
        self._build_law(self.impedance)
        st[OUT_K_HAT] = self.gain.k_hat
        self._read_out()

    def _read_out(self) -> None:
        """Copy the six outputs from :attr:`state` into :attr:`out`."""
        out = self.out
        out.u_V, out.s, out.sigma, out.k_hat, out.H_hat, out.Xi = self._head()

    # ------------------------------------------------------------------ lifecycle hooks
    def on_activate(self, u_V: float) -> None:
        """Lifecycle hook (START): begin from the state of a newly built controller.

        Integrators (manifold, reaching law) are zero, k̂ = k̂(0) (k_m unless
        ``gains.k_hat0``), and the derivative, z and TDE histories are primed: from the
        first sample of the run, and from ``u_V``, the voltage applied now (the
        TDE's u(t−Δt), eq. 16). Both containers are rewritten in place by the same code
        that builds a new controller, so any state a controller adds is reset too; the
        containers and :attr:`out` keep their identity.

        Parameters
        ----------
        u_V
            Voltage at the plant when the controller takes over (the safe voltage), V.
        """
        self._build()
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
        """Feed back the voltage that reached the plant (after limits); TDE uses it next step.

        One call of :func:`~puncture_rt.blocks.controllers.kernel.controller_applied`.
        """
        self._applied(self.state, self.params, u_V)

    def step(self, x_um: float, f_uN: float, xd_um: float, xd_dot: float, xd_ddot: float,
             fd_uN: float) -> ControlOutput:
        """One control step: one call of :func:`~puncture_rt.blocks.controllers.kernel.controller_step`.

        The call goes to its compiled entry point directly (:func:`~puncture_rt.blocks.controllers.kernel.step_entry`).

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
        self._step(self.state, self.params, x_um, f_uN, xd_um, xd_dot, xd_ddot, fd_uN)
        out = self.out
        out.u_V, out.s, out.sigma, out.k_hat, out.H_hat, out.Xi = self._head()
        return out

    @abstractmethod
    def _build_law(self, impedance: Impedance) -> None:
        """Build the law's pieces (manifold, ...) as views onto their slots of the containers."""

    @abstractmethod
    def _set_impedance(self, impedance: Impedance) -> None:
        """Push new impedance parameters into the manifold pieces (params, in place)."""

    @abstractmethod
    def _restart(self) -> None:
        """Restart the manifold pieces from the next measurement (bumpless transfer)."""

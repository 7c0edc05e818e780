"""The one step interface every control law implements.

A controller keeps its whole state in one flat float container (:attr:`Controller.state`)
and its parameters in another (:attr:`Controller.params`); a step is one call of its law's
step kernel over them. Its class says how big they are (:attr:`Controller.state_size`,
:attr:`Controller.params_size`), which kernels step it (:attr:`Controller.step_kernel`,
:attr:`Controller.applied_kernel`) and how its pieces sit on the containers (its
``_build_law``). Conventions every law keeps, so that the tick can record any of them:

* the first six state slots are the outputs ``u_V, s, sigma, k_hat, H_hat, Xi``
  (:data:`~puncture_rt.blocks.controllers.kernel.OUT_U_V` …): u first, then the optional
  signals in the recorded slots ``s, sigma, k_hat, h_hat, xi`` (what they mean for the law
  is its :attr:`Law.signals <puncture_rt.config.laws.Law.signals>`);
* ``params[0]`` is the law's code in the package's dispatch
  (:mod:`puncture_rt.blocks.controllers.dispatch`); a plugin's law leaves it free.

The paper's four laws and their variant are :class:`TdcController` subclasses
(:mod:`puncture_rt.blocks.controllers.laws`); the PID law (:mod:`puncture_rt.blocks.controllers.pid`)
shares only this interface.
"""

from __future__ import annotations

import operator
from abc import ABC, abstractmethod
from collections.abc import Callable
from functools import partial
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from puncture_rt.core.compile import jit
from puncture_rt.config._base import Model
from puncture_rt.config.controller import Gains, Impedance
from puncture_rt.blocks.controllers.kernel import N_OUT
from puncture_rt.core.compile.jit import FloatBuf

#: the controllers' kernels' entry points, by kernel (:func:`step_entry`)
_ENTRIES: dict[int, tuple[Callable[..., float], Callable[..., None]]] = {}


def step_entry(step: Any, applied: Any) -> tuple[Callable[..., float], Callable[..., None]]:
    """(``step``, ``applied``) as the cheapest callables from Python.

    JIT-compiled: their machine-code entry points for the containers' one signature
    (:func:`puncture_rt.core.compile.jit.entry_point`). Compiled ahead of time, or interpreted: the
    functions themselves.
    """
    key = id(step)
    if key not in _ENTRIES:
        c = np.zeros(1)  # for its type: the containers' (float64, 1-D, C-contiguous); not from an arena
        _ENTRIES[key] = (jit.entry_point(step, c, c, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), jit.entry_point(applied, c, c, 0.0))
    return _ENTRIES[key]


@dataclass(slots=True)
class ControlOutput:
    """What one step returns; one instance per controller, overwritten every step.

    The five signals are the recorded slots; what they hold depends on the law (its
    ``Law.signals``). For the paper's laws:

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
    """A control law's controller. Pure computation: no I/O; per step one kernel call and one small list.

    Parameters
    ----------
    gains
        The shared control parameters (``[gains]``: Δt, the paper's gains).
    impedance
        Initial target impedance (eq. 2).
    params
        The law's own parameters (``[controllers.<name>]``), for a law with a parameter model.
    """

    name: ClassVar[str]
    #: floats in :attr:`state` (outputs first) and in :attr:`params`
    state_size: ClassVar[int]
    params_size: ClassVar[int]
    #: ``step(st, pr, x_um, f_uN, xd_um, xd_dot, xd_ddot, fd_uN) -> u_V`` and ``applied(st, pr, u_V)``, ``@njit``
    step_kernel: ClassVar[Any]
    applied_kernel: ClassVar[Any]
    #: the law's code at ``params[0]`` in the package's dispatch (-1: a plugin's, none)
    law: ClassVar[int] = -1

    def __init__(self, gains: Gains, impedance: Impedance, params: Model | None = None) -> None:
        self.gains = gains
        self.impedance = impedance
        self.law_params = params
        #: the controller's whole state, one flat float container (outputs at ``OUT_*``)
        self.state: FloatBuf = jit.zeros(self.state_size)
        #: the controller's parameters, one flat float container
        self.params: FloatBuf = jit.zeros(self.params_size)
        self.out = ControlOutput()
        self.active = False
        cls = type(self)  # through the class: a plain function (interpreted) must not bind as a method
        self._step, self._applied = step_entry(cls.step_kernel, cls.applied_kernel)
        # the outputs as a list in one C call: a view's tolist() (compiled), a slice (interpreted)
        self._head: Callable[[], Any] = (
            self.state[:N_OUT].tolist if jit.ENABLED else partial(operator.getitem, self.state, slice(0, N_OUT)))
        self._build()

    def _build(self) -> None:
        """(Re)write both containers as for a newly built controller, in place.

        The piece wrappers are rebuilt as views onto their slots; the container
        objects and :attr:`out` keep their identity (the loop holds references to them).
        """
        st, pr = self.state, self.params
        for i in range(len(st)):
            st[i] = 0.0
        for i in range(len(pr)):
            pr[i] = 0.0
        if self.law >= 0:
            pr[0] = float(self.law)
        self._build_law(self.impedance)
        self._read_out()

    def _read_out(self) -> None:
        """Copy the six outputs from :attr:`state` into :attr:`out`."""
        out = self.out
        out.u_V, out.s, out.sigma, out.k_hat, out.H_hat, out.Xi = self._head()

    # ------------------------------------------------------------------ lifecycle hooks
    def on_activate(self, u_V: float) -> None:
        """Lifecycle hook (START): begin from the state of a newly built controller.

        Both containers are rewritten in place by the same code that builds a new
        controller, so any state a controller adds is reset too; the containers and
        :attr:`out` keep their identity. Then :meth:`_start` tells the law the voltage
        applied now.

        Parameters
        ----------
        u_V
            Voltage at the plant when the controller takes over (the safe voltage), V.
        """
        self._build()
        self._start(u_V)
        self.active = True

    def on_deactivate(self) -> None:
        """Lifecycle hook (STOP, fault): the controller no longer commands the output.

        Its state is kept for inspection; the next :meth:`on_activate` starts afresh.
        """
        self.active = False

    def set_impedance(self, impedance: Impedance, *, bumpless: bool = False) -> None:
        """Change the target impedance at a phase boundary.

        ``bumpless=False`` carries every state over (the paper). ``bumpless=True`` also
        restarts the objective's states (:meth:`_restart`).
        """
        self.impedance = impedance
        self._set_impedance(impedance)
        if bumpless:
            self._restart()

    def applied(self, u_V: float) -> None:
        """Feed back the voltage that reached the plant (after limits): one call of the law's applied kernel."""
        self._applied(self.state, self.params, u_V)

    def step(self, x_um: float, f_uN: float, xd_um: float, xd_dot: float, xd_ddot: float,
             fd_uN: float) -> ControlOutput:
        """One control step: one call of the law's step kernel (its compiled entry point).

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
    def on_gap(self, missed: int) -> None:
        """Gap policy: the next :meth:`step` follows ``missed`` skipped periods (``loop.gap_policy = "hold"``)."""

    @abstractmethod
    def _start(self, u_V: float) -> None:
        """START: the voltage applied now, ``u_V`` (V), on a freshly built state."""

    @abstractmethod
    def _build_law(self, impedance: Impedance) -> None:
        """Write the law's parameters and initial state into the containers (pieces as views onto slots)."""

    @abstractmethod
    def _set_impedance(self, impedance: Impedance) -> None:
        """Push new impedance parameters into the law's params, in place."""

    @abstractmethod
    def _restart(self) -> None:
        """Restart the objective's states from the next measurement (bumpless transfer)."""

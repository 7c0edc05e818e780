"""A scenario's phases run back to back, with impedance changes at phase starts.

A phase ends when its duration has elapsed or, if it sets ``end_on_force_drop_uN``,
as soon as the measured force falls that far below its peak in the phase (the chorion
giving way). References are evaluated in the time since the phase was entered.
"""

from __future__ import annotations

from dataclasses import dataclass

from puncture_rt.config.controller import Impedance
from puncture_rt.config.scenario import Scenario
from puncture_rt.references.trajectory import Reference, compile_trajectory


@dataclass(frozen=True, slots=True)
class CompiledPhase:
    """One phase, ready to evaluate."""

    index: int
    name: str
    duration_ns: int
    force: Reference
    position: Reference
    impedance: Impedance
    force_drop_uN: float | None
    bumpless: bool = False  # restart the controller's objective states on entry (Phase.transfer)


class PhaseSequence:
    """Tracks the active phase and evaluates its references.

    Parameters
    ----------
    scenario
        The phases.
    impedance
        The run's initial impedance; each phase's override applies on top of the
        impedance in force before it (so changes accumulate).
    """

    def __init__(self, scenario: Scenario, impedance: Impedance) -> None:
        phases: list[CompiledPhase] = []
        for i, (p, imp) in enumerate(zip(scenario.phases, scenario.impedances(impedance))):
            phases.append(CompiledPhase(i, p.name, round(p.duration_s * 1e9), compile_trajectory(p.force),
                                        compile_trajectory(p.position), imp, p.end_on_force_drop_uN,
                                        (p.transfer or scenario.transfer) == "bumpless"))
        self.phases: tuple[CompiledPhase, ...] = tuple(phases)
        self.names: list[str] = [p.name for p in phases]
        #: nominal length (sum of durations), ns; a phase that ends early shortens the run
        self.nominal_ns: int = sum(p.duration_ns for p in phases)
        #: optional cap on the run length (``--duration``), ns
        self.limit_ns: int | None = None
        self.index = -1
        self.entered_ns = 0
        self._peak_f = 0.0
        self.end_reason = ""

    def reset(self) -> None:
        """Before the first phase."""
        self.index = -1
        self.entered_ns = 0

    def due(self, t_run_ns: int, f_uN: float) -> bool:
        """Whether the active phase is over at t_run_ns (sets :attr:`end_reason`)."""
        if self.index < 0:
            self.end_reason = "start"
            return True
        ph = self.phases[self.index]
        last_runs_on = self.limit_ns is not None and self.index == len(self.phases) - 1
        if not last_runs_on and t_run_ns - self.entered_ns >= ph.duration_ns:
            self.end_reason = "duration"
            return True
        drop = ph.force_drop_uN
        if drop is not None:
            if f_uN > self._peak_f:
                self._peak_f = f_uN
            elif f_uN < self._peak_f - drop:
                self.end_reason = "force_drop"
                return True
        return False

    def enter(self, index: int, *, t_run_ns: int, x_um: float, f_uN: float) -> CompiledPhase:
        """Make ``index`` the active phase, latching the measured values for hold/move."""
        ph = self.phases[index]
        ph.position.start(x_um)
        ph.force.start(f_uN)
        self.index = index
        self.entered_ns = t_run_ns
        self._peak_f = f_uN
        return ph

"""A scenario's phases run back to back, with impedance changes at phase starts."""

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
    start_ns: int
    end_ns: int
    force: Reference
    position: Reference
    impedance: Impedance


class PhaseSequence:
    """Evaluates the active phase's references at a time since run start.

    Parameters
    ----------
    scenario
        The phases.
    impedance
        The run's initial impedance; each phase's override applies on top of the
        impedance in force when it starts (so changes accumulate).
    """

    def __init__(self, scenario: Scenario, impedance: Impedance) -> None:
        phases: list[CompiledPhase] = []
        t = 0
        imp = impedance
        for i, p in enumerate(scenario.phases):
            if p.impedance is not None:
                imp = p.impedance.apply(imp)
            end = t + round(p.duration_s * 1e9)
            phases.append(CompiledPhase(i, p.name, t, end, compile_trajectory(p.force),
                                        compile_trajectory(p.position), imp))
            t = end
        self.phases: tuple[CompiledPhase, ...] = tuple(phases)
        self.names: list[str] = [p.name for p in phases]
        self.duration_ns: int = t
        self.index = -1

    def phase_at(self, t_ns: int) -> int:
        """Index of the phase that holds at t_ns (the last one after the end)."""
        i = max(self.index, 0)
        phases = self.phases
        while i + 1 < len(phases) and t_ns >= phases[i].end_ns:
            i += 1
        return i

    def enter(self, index: int, *, x_um: float, f_uN: float) -> CompiledPhase:
        """Make ``index`` the active phase, latching the measured values for hold/move."""
        ph = self.phases[index]
        ph.position.start(x_um)
        ph.force.start(f_uN)
        self.index = index
        return ph

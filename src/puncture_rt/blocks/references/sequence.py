"""A scenario's phases run back to back, with impedance changes at phase starts.

A phase ends when its duration has elapsed or, if it sets ``end_on_force_drop_uN``,
as soon as the measured force falls that far below its peak in the phase (the chorion
giving way), or, if it sets ``end_on_target_um``, once the measured position has stayed
within that tolerance of the position reference's end value for ``target_dwell_s`` after
the reference got there (the needle is back at its target; the duration is then a cap).
References are evaluated in the time since the phase was entered.

The sequence's per-tick state (active index, entry time, the force peak in the phase)
lives in one float container, :attr:`PhaseSequence.state` (indices ``SQ_*``); the due
check is the kernel :func:`phase_due`, which :meth:`PhaseSequence.due` and the loop's
compiled block both call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from puncture_rt.core.compile import jit
from puncture_rt.config.controller import Impedance
from puncture_rt.config.scenario import Scenario
from puncture_rt.core.compile.jit import FloatBuf
from puncture_rt.blocks.references.trajectory import Reference, compile_trajectory, reference_end

#: :attr:`PhaseSequence.state` slots: active phase index (−1 before the first),
#: run time the phase was entered (ns), the largest force measured in the phase (µN);
#: the on-target end of the active phase: the target (µm), the tolerance (µm, NaN: the
#: phase has none), the run time from which it is tested (ns), the dwell (ns), and the run
#: time the position last entered the band (ns, −1: outside).
SQ_INDEX = 0
SQ_ENTERED_NS = 1
SQ_PEAK_F = 2
SQ_TARGET_UM = 3
SQ_TOL_UM = 4
SQ_TEST_FROM_NS = 5
SQ_DWELL_NS = 6
SQ_IN_BAND_NS = 7
SQ_SIZE = 8

#: :func:`phase_due` results.
DUE_NO = 0
DUE_START = 1
DUE_DURATION = 2
DUE_FORCE_DROP = 3
DUE_ON_TARGET = 4
#: ``end_reason`` by :func:`phase_due` result.
DUE_REASONS: tuple[str, ...] = ("", "start", "duration", "force_drop", "on_target")


@jit.njit
def _on_target(sq_st: FloatBuf, t_run_ns: int, x_um: float) -> bool:
    """The on-target end: ``x_um`` has stayed within the tolerance of the target for the dwell."""
    if t_run_ns < sq_st[SQ_TEST_FROM_NS] or not abs(x_um - sq_st[SQ_TARGET_UM]) <= sq_st[SQ_TOL_UM]:
        sq_st[SQ_IN_BAND_NS] = -1.0
        return False
    if sq_st[SQ_IN_BAND_NS] < 0.0:
        sq_st[SQ_IN_BAND_NS] = float(t_run_ns)
    return t_run_ns - sq_st[SQ_IN_BAND_NS] >= sq_st[SQ_DWELL_NS]


# (7 parameters: a kernel takes scalars and containers, not objects)
@jit.njit
def phase_due(sq_st: FloatBuf, duration_ns: int, drop_uN: float, last_runs_on: bool,
              t_run_ns: int, f_uN: float, x_um: float) -> int:
    """Whether the active phase is over at ``t_run_ns``, and why.

    Parameters
    ----------
    sq_st
        The sequence state (``SQ_*``); the force peak is updated in place.
    duration_ns
        The active phase's duration, ns.
    drop_uN
        Its force-drop threshold, µN; NaN when the phase has none.
    last_runs_on
        The active phase is the last and the run has a length cap: it runs until the cap,
        not until its duration.
    t_run_ns
        Time since the run started, ns.
    f_uN
        Measured force, µN.
    x_um
        Measured position, µm (the on-target end, whose target and tolerance are in ``sq_st``).

    Returns
    -------
    int
        ``DUE_NO`` (0), ``DUE_START`` (1: no phase entered yet), ``DUE_DURATION`` (2),
        ``DUE_FORCE_DROP`` (3: the force fell ``drop_uN`` below its peak in the phase) or
        ``DUE_ON_TARGET`` (4: the position stayed within the tolerance for the dwell).
    """
    if sq_st[SQ_INDEX] < 0.0:
        return DUE_START
    if not last_runs_on and t_run_ns - int(sq_st[SQ_ENTERED_NS]) >= duration_ns:
        return DUE_DURATION
    if drop_uN == drop_uN:  # not NaN: the phase ends on a force drop
        if f_uN > sq_st[SQ_PEAK_F]:
            sq_st[SQ_PEAK_F] = f_uN
        elif f_uN < sq_st[SQ_PEAK_F] - drop_uN:
            return DUE_FORCE_DROP
    if sq_st[SQ_TOL_UM] == sq_st[SQ_TOL_UM] and _on_target(sq_st, t_run_ns, x_um):  # not NaN: it has one
        return DUE_ON_TARGET
    return DUE_NO


@jit.njit
def phase_enter(sq_st: FloatBuf, index: int, t_run_ns: int, f_uN: float) -> None:
    """Make ``index`` the active phase, entered at ``t_run_ns`` with force ``f_uN`` (the first peak)."""
    sq_st[SQ_INDEX] = float(index)
    sq_st[SQ_ENTERED_NS] = float(t_run_ns)
    sq_st[SQ_PEAK_F] = f_uN
    sq_st[SQ_IN_BAND_NS] = -1.0


@dataclass(frozen=True, slots=True)
class CompiledPhase:
    """One phase, ready to evaluate.

    What a compiled block needs per phase: :attr:`duration_ns`, :attr:`drop_uN` (NaN when
    none), and :attr:`position` / :attr:`force` as ``(kind, params)`` for
    :func:`~puncture_rt.blocks.references.trajectory.trajectory_at`.
    """

    index: int
    name: str
    duration_ns: int
    force: Reference
    position: Reference
    impedance: Impedance
    force_drop_uN: float | None
    bumpless: bool = False  # restart the controller's objective states on entry (Phase.transfer)
    target_tol_um: float | None = None  # the on-target end's tolerance, µm (Phase.end_on_target_um)
    target_dwell_ns: int = 0            # and how long the position must stay within it, ns

    @property
    def drop_uN(self) -> float:
        """The force-drop threshold for :func:`phase_due`, µN: NaN when the phase has none."""
        return math.nan if self.force_drop_uN is None else self.force_drop_uN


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
        for i, (p, imp) in enumerate(zip(scenario.run_phases, scenario.impedances(impedance))):
            phases.append(CompiledPhase(i, p.name, round(p.duration_s * 1e9), compile_trajectory(p.force),
                                        compile_trajectory(p.position), imp, p.end_on_force_drop_uN,
                                        (p.transfer or scenario.transfer) == "bumpless",
                                        p.end_on_target_um, round(p.target_dwell_s * 1e9)))
        self.phases: tuple[CompiledPhase, ...] = tuple(phases)
        self.names: list[str] = [p.name for p in phases]
        #: nominal length (sum of durations), ns; a phase that ends early shortens the run
        self.nominal_ns: int = sum(p.duration_ns for p in phases)
        #: optional cap on the run length (``--duration``), ns
        self.limit_ns: int | None = None
        #: the per-tick state (``SQ_*``); rewritten in place, never replaced
        self.state: FloatBuf = jit.floats([-1.0, 0.0, 0.0, 0.0, math.nan, 0.0, 0.0, -1.0])
        self.end_reason = ""

    @property
    def index(self) -> int:
        """The active phase (−1 before the first)."""
        return int(self.state[SQ_INDEX])

    @property
    def entered_ns(self) -> int:
        """Run time the active phase was entered, ns."""
        return int(self.state[SQ_ENTERED_NS])

    @property
    def _peak_f(self) -> float:
        """The largest force measured in the active phase, µN."""
        return float(self.state[SQ_PEAK_F])

    def reset(self) -> None:
        """Before the first phase."""
        self.state[SQ_INDEX] = -1.0
        self.state[SQ_ENTERED_NS] = 0.0

    def due(self, t_run_ns: int, f_uN: float, x_um: float) -> bool:
        """Whether the active phase is over at t_run_ns (sets :attr:`end_reason`)."""
        i = int(self.state[SQ_INDEX])
        if i < 0:
            code = phase_due(self.state, 0, math.nan, False, t_run_ns, f_uN, x_um)
        else:
            ph = self.phases[i]
            last_runs_on = self.limit_ns is not None and i == len(self.phases) - 1
            code = phase_due(self.state, ph.duration_ns, ph.drop_uN, last_runs_on, t_run_ns, f_uN, x_um)
        if code == DUE_NO:
            return False
        self.end_reason = DUE_REASONS[code]
        return True

    def enter(self, index: int, *, t_run_ns: int, x_um: float, f_uN: float) -> CompiledPhase:
        """Make ``index`` the active phase, latching the measured values for hold/move."""
        ph = self.phases[index]
        ph.position.start(x_um)
        ph.force.start(f_uN)
        phase_enter(self.state, index, t_run_ns, f_uN)
        st = self.state
        if ph.target_tol_um is None:
            st[SQ_TOL_UM] = math.nan
        else:  # the position reference's end value, tested once the reference is there
            target_um, settled_s = reference_end(ph.position.kind, ph.position.params)
            st[SQ_TARGET_UM] = target_um
            st[SQ_TOL_UM] = ph.target_tol_um
            st[SQ_TEST_FROM_NS] = float(t_run_ns + round(settled_s * 1e9))
            st[SQ_DWELL_NS] = float(ph.target_dwell_ns)
        return ph

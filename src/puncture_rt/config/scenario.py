"""Reference trajectories and phase sequences (section IV; shapes chosen by us, docs/reading-decisions.md §7).

Every trajectory is a function of the time since its phase started. Values are µm for
position and µN for force.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from puncture_rt.config._base import LocatedValueError, Model, safe_name
from puncture_rt.config.controller import Impedance, ImpedanceOverride

#: Longest phase or run, s (24 h): longer is a typo, and its tick count overflows buffers.
DURATION_MAX_S: float = 86_400.0
#: Largest reference value, µm or µN (1 m, 1 N): far outside any cell rig, still finite
#: after the sums and derivatives of any trajectory.
REFERENCE_MAX: float = 1e6
#: Shortest trajectory time constant (period, ramp or move duration), s.
TIME_CONSTANT_MIN_S: float = 1e-6



class Constant(Model):
    """r(t) = value."""

    kind: Literal["constant"] = "constant"
    value: float = Field(0.0, ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="value, µm or µN")


class Step(Model):
    """r(t) = initial for t < t_step_s, final afterwards (derivatives taken as zero)."""

    kind: Literal["step"] = "step"
    initial: float = Field(0.0, ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="value before the step, µm or µN")
    final: float = Field(..., ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="value after the step, µm or µN")
    t_step_s: float = Field(0.0, ge=0.0, le=DURATION_MAX_S, description="step time from phase start, s")


class Cosine(Model):
    """r(t) = offset − amplitude·cos(2π·t/period_s): starts at offset − amplitude with zero slope."""

    kind: Literal["cosine"] = "cosine"
    offset: float = Field(..., ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="mean value, µm or µN")
    amplitude: float = Field(..., ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="amplitude, µm or µN")
    period_s: float = Field(..., ge=TIME_CONSTANT_MIN_S, le=DURATION_MAX_S, description="period, s (≥ 1 µs)")


class Compound(Model):
    """r(t) = offset − Σ amplitudes[i]·cos(2π·t/periods_s[i]): a compound-frequency trajectory."""

    kind: Literal["compound"] = "compound"
    offset: float = Field(..., ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="mean value, µm or µN")
    amplitudes: list[Annotated[float, Field(ge=-REFERENCE_MAX, le=REFERENCE_MAX)]] = Field(
        ..., min_length=1, max_length=64, description="component amplitudes, µm or µN")
    periods_s: list[Annotated[float, Field(ge=TIME_CONSTANT_MIN_S, le=DURATION_MAX_S)]] = Field(
        ..., min_length=1, max_length=64, description="component periods, s (each ≥ 1 µs)")

    @model_validator(mode="after")
    def _same_length(self) -> "Compound":
        if len(self.amplitudes) != len(self.periods_s):
            raise ValueError("amplitudes and periods_s must have the same length")
        if any(p <= 0.0 for p in self.periods_s):
            raise ValueError("every period must be > 0 s")
        return self


class Quadratic(Model):
    """r(t) = start + (end − start)·(t/duration_s)², then end: the puncture force ramp."""

    kind: Literal["quadratic"] = "quadratic"
    start: float = Field(0.0, ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="value at phase start, µm or µN")
    end: float = Field(..., ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="value at t = duration_s, µm or µN")
    duration_s: float = Field(..., ge=TIME_CONSTANT_MIN_S, le=DURATION_MAX_S, description="ramp duration, s (≥ 1 µs)")


class Hold(Model):
    """r(t) = the measured value latched when the phase starts (e.g. hold position for injection)."""

    kind: Literal["hold"] = "hold"


class Move(Model):
    """Quintic (minimum-jerk) move from the value latched at phase start to ``target``."""

    kind: Literal["move"] = "move"
    target: float = Field(..., ge=-REFERENCE_MAX, le=REFERENCE_MAX, description="end value, µm or µN")
    duration_s: float = Field(..., ge=TIME_CONSTANT_MIN_S, le=DURATION_MAX_S, description="move duration, s (≥ 1 µs)")


#: How the controller's states pass into a phase (docs/controllers.md, *Phase transfer*):
#: ``carry`` keeps every state, as the paper prints; ``bumpless`` restarts the objective's
#: states (force-error filter, z history, manifold integral) from the current measurement.
Transfer = Literal["carry", "bumpless"]

#: A phase's part in a puncture cycle (docs/session.md, *A puncture session*).
PhaseRole = Literal["approach", "penetration", "injection", "retraction", "settle"]
#: Most phases a run can record: the sample's phase index is one byte.
PHASES_MAX: int = 255

Trajectory = Annotated[
    Constant | Step | Cosine | Compound | Quadratic | Hold | Move, Field(discriminator="kind")
]


class Phase(Model):
    """One phase of a scenario: references, an optional impedance change, a duration."""

    name: str = Field(..., min_length=1, max_length=32, pattern=r"^[A-Za-z0-9_\-]+$",
                      description="phase name, recorded with every sample")
    duration_s: float = Field(..., gt=0.0, le=DURATION_MAX_S, description="phase duration, s (> 0, ≤ 24 h)")
    force: Trajectory = Field(default_factory=Constant, description="desired force f_d, µN")
    position: Trajectory = Field(default_factory=Constant, description="desired position x_d, µm")
    impedance: ImpedanceOverride | None = Field(None, description="impedance change at phase start")
    transfer: Transfer | None = Field(None, description="controller transfer into this phase: carry | bumpless "
                                                        "(default: the scenario's)")
    end_on_force_drop_uN: float | None = Field(
        None, gt=0.0, le=REFERENCE_MAX,
        description="end the phase early when the measured force falls this far below its peak "
                    "in the phase, µN (puncture detection)",
    )
    end_on_target_um: float | None = Field(
        None, gt=0.0, le=REFERENCE_MAX,
        description="end the phase once the measured position has stayed within this distance of the "
                    "position reference's end value for target_dwell_s, after the reference got there, µm; "
                    "duration_s is then a cap, and a phase that reaches it ends off target (a warning)",
    )
    target_dwell_s: float = Field(0.1, ge=0.0, le=DURATION_MAX_S,
                                  description="how long the position must stay within end_on_target_um, s")
    role: PhaseRole | None = Field(None, description="what the phase is in a puncture cycle, for the per-embryo "
                                                     "summary: approach | penetration | injection | retraction | "
                                                     "settle")

    @model_validator(mode="after")
    def _target_end(self) -> "Phase":
        if self.end_on_target_um is not None and not isinstance(self.position, (Constant, Hold, Move)):
            raise LocatedValueError("end_on_target_um", f"needs a position reference with an end value "
                                                        f"(constant, hold or move), not {self.position.kind}")
        return self


class Scenario(Model):
    """A sequence of phases run back to back."""

    name: str = Field("scenario",
                      description="scenario name, part of the default recording file name: letters, digits, "
                                  "'_', '-', '.', at most 64, not starting with '.'")
    phases: list[Phase] = Field(..., min_length=1, max_length=PHASES_MAX, description="phases, in order")
    repeat: int = Field(1, ge=1, le=PHASES_MAX,
                        description="run the phases this many times back to back (a puncture session: one "
                                    "cycle per embryo); each cycle's phases are named <name>-<cycle>")

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        return safe_name(v, what="the scenario name")
    transfer: Transfer = Field("carry", description="controller transfer at phase boundaries: carry (the paper) "
                                                    "| bumpless; a phase's own transfer wins")

    @model_validator(mode="after")
    def _unique(self) -> "Scenario":
        names = [p.name for p in self.phases]
        if len(set(names)) != len(names):
            raise ValueError(f"phase names must be unique, got {names}")
        if self.repeat * len(self.phases) > PHASES_MAX:
            raise LocatedValueError("repeat", f"{self.repeat} cycles of {len(self.phases)} phases are "
                                              f"{self.repeat * len(self.phases)} phases, more than the "
                                              f"{PHASES_MAX} a recording can index")
        if self.duration_s > DURATION_MAX_S:
            raise LocatedValueError("phases", f"the phases last {self.duration_s:g} s in all, "
                                              f"more than {DURATION_MAX_S:g} s (24 h)")
        return self

    def impedances(self, base: Impedance) -> list[Impedance]:
        """The impedance in force in each phase: each override applies on top of the one before.

        Raises
        ------
        LocatedValueError
            A merged impedance breaks a rule (Note 2); ``field`` names the phase.
        """
        out: list[Impedance] = []
        imp = base
        for i, p in enumerate(self.run_phases):
            if p.impedance is not None:
                try:
                    imp = p.impedance.apply(imp)
                except ValidationError as exc:
                    rule = str(exc.errors(include_url=False)[0]["msg"]).removeprefix("Value error, ")
                    raise LocatedValueError(f"phases[{i}].impedance",
                                            f"merged with the impedance before it: {rule}") from None
            out.append(imp)
        return out

    @property
    def run_phases(self) -> list[Phase]:
        """The phases as they run: :attr:`phases` :attr:`repeat` times, named ``<name>-<cycle>`` when repeated."""
        if self.repeat == 1:
            return list(self.phases)
        width = len(str(self.repeat))
        return [p.model_copy(update={"name": f"{p.name}-{k + 1:0{width}d}"})
                for k in range(self.repeat) for p in self.phases]

    @property
    def duration_s(self) -> float:
        """Total duration (the longest, when phases end early), s."""
        return self.repeat * sum(p.duration_s for p in self.phases)

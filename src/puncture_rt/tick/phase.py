"""The phase container the tick reads: the active phase's end conditions, references and constants."""

from __future__ import annotations

import math

from puncture_rt.core.compile import jit
from puncture_rt.core.compile.jit import FloatBuf
from puncture_rt.blocks.references.sequence import PhaseSequence
from puncture_rt.tick.kernel import (PH_DROP_UN, PH_DURATION_NS, PH_FRC_KIND, PH_INDEX, PH_K_F, PH_LAST_RUNS_ON,
                                     PH_LIMIT_NS, PH_POS_KIND, PH_SAFE_V, PH_SIZE, PH_STOP_STEP)


class PhaseTable:
    """One body's phase container (``PH_*``), rewritten in place at every phase entry.

    Parameters
    ----------
    sequence
        The scenario's phases.
    safe_V, stop_step_V
        The body's safe output and the stop ramp's step per tick, V (written with every phase).

    Attributes
    ----------
    ph
        The container (``tick.kernel`` ``PH_*``).
    pos_pr, frc_pr
        The active phase's position and force references' parameters.
    """

    __slots__ = ("seqn", "safe_V", "stop_step_V", "ph", "pos_pr", "frc_pr")

    def __init__(self, sequence: PhaseSequence, safe_V: float, stop_step_V: float) -> None:
        self.seqn = sequence
        self.safe_V = safe_V
        self.stop_step_V = stop_step_V
        self.ph: FloatBuf = jit.zeros(PH_SIZE)
        self.pos_pr: FloatBuf = None
        self.frc_pr: FloatBuf = None

    @property
    def k_f(self) -> float:
        """The active phase impedance's k_f (recorded with every sample)."""
        return float(self.ph[PH_K_F])

    def load(self, idx: int) -> None:
        """Point the kernels at phase ``idx``: its end conditions and references."""
        seqn = self.seqn
        cp = seqn.phases[idx]
        ph = self.ph
        ph[PH_DURATION_NS] = float(cp.duration_ns)
        ph[PH_DROP_UN] = math.nan if cp.force_drop_uN is None else float(cp.force_drop_uN)
        ph[PH_LAST_RUNS_ON] = 1.0 if (seqn.limit_ns is not None and idx == len(seqn.phases) - 1) else 0.0
        ph[PH_LIMIT_NS] = -1.0 if seqn.limit_ns is None else float(seqn.limit_ns)
        ph[PH_POS_KIND] = float(cp.position.kind)
        ph[PH_FRC_KIND] = float(cp.force.kind)
        ph[PH_K_F] = float(cp.impedance.k_f)
        ph[PH_INDEX] = float(idx)
        ph[PH_SAFE_V] = self.safe_V
        ph[PH_STOP_STEP] = self.stop_step_V
        self.pos_pr = cp.position.params
        self.frc_pr = cp.force.params

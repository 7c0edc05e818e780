"""The robust objective and its hard constraints (issue 19, item 4).

A candidate runs every (plant, trajectory) of a set, plus the margin runs (the nominal
rig, each trajectory, M̃ × ``margin_m_tilde``). Its objective is

    J = Q_q(f RMSE) + w·Q_q(f MAX)      [µN]

over the set's runs (Q_q: the q-quantile, the worst case at q = 1, a measured value
never interpolated). It is **feasible** only when no run faults or errs, no run's rms of u
above 500 Hz exceeds the chatter cap, k̂ has settled on every run (its change over the last
quarter ≤ ``k_hat_drift_max`` of its end value; laws with an adaptive gain only) and no
margin run faults. A feasible candidate costs J; an infeasible one costs

    10⁴·(1 + mean penalty over its runs) + min(J_ok, 50)

(a fault: 1 + the fraction of the run it did not finish; a chatter excess: 0.25 + up to
0.5; an unsettled k̂: 0.25; J_ok over the runs that finished), above every feasible
candidate, lower the closer it came, so the staircases still climb out of infeasibility.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from puncture_rt.apps.sweep.runner import Outcome
from puncture_rt.apps.tuning.cost import FAULT_COST, Score

#: Largest part of an infeasible candidate's cost that its accuracy may set, µN (a tie-breaker only).
TIE_BREAK_CAP_UN: float = 50.0


@dataclass(frozen=True, slots=True)
class Limits:
    """The constraints as applied (the chatter cap resolved against the start)."""

    chatter_cap_V: float
    k_hat_drift_max: float
    check_k_hat: bool
    quantile: float
    max_weight: float


@dataclass(frozen=True, slots=True)
class RobustScore(Score):
    """A candidate's robust figures (``cost``, ``worst``, ``outcomes`` as :class:`Score`; ``outcomes``: the set's runs).

    Attributes
    ----------
    objective_uN
        J over the runs that finished (NaN when none did), µN.
    rmse_q_uN, max_q_uN
        Q_q of force RMSE and of force MAX over the runs that finished, µN.
    chatter_max_V
        Largest rms of u above 500 Hz over the runs that finished, V.
    k_hat_end
        (smallest, largest) k̂ at the end of the runs that finished, µm/s².
    margin_ok
        No margin run faulted (None: the law has no M̃, no margin runs).
    violations
        One line per broken constraint (empty: feasible).
    margin
        The margin runs.
    """

    objective_uN: float = math.nan
    rmse_q_uN: float = math.nan
    max_q_uN: float = math.nan
    chatter_max_V: float = math.nan
    k_hat_end: tuple[float, float] = (math.nan, math.nan)
    margin_ok: bool | None = None
    violations: tuple[str, ...] = ()
    margin: tuple[Outcome, ...] = ()

    @property
    def feasible(self) -> bool:
        """Every hard constraint holds."""
        return not self.violations

    @property
    def faults(self) -> int:
        """Runs of the set that faulted or could not run."""
        return sum(1 for o in self.outcomes if not o.ok)


def quantile(xs: Sequence[float], q: float) -> float:
    """The q-quantile of ``xs``, a value of ``xs`` (the max at q = 1); NaN if empty."""
    if not xs:
        return math.nan
    return float(np.quantile(np.asarray(xs, dtype=float), q, method="higher"))


def _penalty(o: Outcome, lim: Limits) -> tuple[float, str | None]:
    if o.error is not None:
        return 2.0, f"{o.rig_source}: cannot run ({o.error.splitlines()[0]})"
    if o.fault is not None:
        frac = min(o.ran_s / o.planned_s, 1.0) if o.planned_s > 0 else 0.0
        return 2.0 - frac, f"{o.rig_source}: fault {o.fault} at {o.fault_t_s or 0.0:.3g} s"
    pen, why = 0.0, []
    if not o.u_hf_rms_V <= lim.chatter_cap_V:
        pen += 0.25 + 0.5 * min(1.0, o.u_hf_rms_V / lim.chatter_cap_V - 1.0)
        why.append(f"chatter {o.u_hf_rms_V:.3g} V > {lim.chatter_cap_V:.3g} V")
    if lim.check_k_hat and not o.k_hat_drift <= lim.k_hat_drift_max:
        pen += 0.25
        why.append(f"k̂ unsettled ({100 * o.k_hat_drift:.3g} % over the last quarter)")
    return pen, (f"{o.rig_source}: " + ", ".join(why)) if why else None


def robust_score(runs: Sequence[Outcome], margin: Sequence[Outcome], lim: Limits) -> RobustScore:
    """The cost, figures and violations of one candidate (module docstring)."""
    ok = [o for o in runs if o.ok]
    rmse = quantile([o.force_rmse_uN for o in ok], lim.quantile)
    fmax = quantile([o.force_max_uN for o in ok], lim.quantile)
    j = rmse + lim.max_weight * fmax if ok else math.nan
    pens = [_penalty(o, lim) for o in runs]
    violations = [w for _, w in pens if w is not None]
    margin_pen = 0.0
    for o in margin:
        if not o.ok:
            frac = min(o.ran_s / o.planned_s, 1.0) if o.planned_s > 0 else 0.0
            margin_pen += 2.0 - frac
            violations.append(f"margin (M̃ × {o.m_tilde or 0.0:.3g} V·s²/µm, {o.rig_source}): "
                              f"{o.fault or 'cannot run'}")
    n = len(runs) + len(margin)
    if not violations and math.isfinite(j):
        cost = j
    else:
        mean_pen = (sum(p for p, _ in pens) + margin_pen) / max(1, n)
        tie = min(j, TIE_BREAK_CAP_UN) if math.isfinite(j) else TIE_BREAK_CAP_UN
        cost = FAULT_COST * (1.0 + mean_pen) + tie
    worst = max(runs, key=lambda o: (not o.ok, o.force_rmse_uN if math.isfinite(o.force_rmse_uN) else math.inf),
                default=None)
    k_end = [o.k_hat_end for o in ok if math.isfinite(o.k_hat_end)]
    return RobustScore(cost=cost, worst=worst, outcomes=tuple(runs), objective_uN=j, rmse_q_uN=rmse, max_q_uN=fmax,
                       chatter_max_V=max((o.u_hf_rms_V for o in ok), default=math.nan),
                       k_hat_end=(min(k_end), max(k_end)) if k_end else (math.nan, math.nan),
                       margin_ok=all(o.ok for o in margin) if margin else None,
                       violations=tuple(violations), margin=tuple(margin))

"""Stage 1: the paper's Note 4 (section IV-C) as staircases.

Note 4, as the paper writes it, for the controllers that have each parameter:

(1) m_d, b_d and k_d start at their configured values (so Υ is known);
(2) c1 = c2 = 1 and k1 = k2 = k3 = 0; M̃ starts very small and is raised until the
    performance degrades; c1 and c2 the same way;
(3) ρ goes down from 1;
(4) k1 goes up from 0, then k2, then k3;
(5) k_m is chosen by trial; γ goes up from 0; μ goes down from a large value;
(6) k_d goes up or down, then b_d, then m_d (the "finally" of step 6);
(7) α goes up from 0.

Each staircase walks its rungs in order and stops at the first rung whose cost is worse
than the best so far by more than ``tol``; the parameter keeps its best rung, or, when
that worse rung faulted (an edge of stability), one kept rung short of it (our margin). Rungs are
scored a batch at a time so the pool stays busy (a batch may run past the stop; those
runs are wasted, not used). "0" is :data:`~puncture_rt.apps.tuning.space.ZERO` where the
schema needs a positive value. The ladders are ours (the paper gives none):
geometric, with the ratios in :func:`note4_stairs`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum

from puncture_rt.apps.tuning.cost import Score
from puncture_rt.apps.tuning.evaluate import Evaluator
from puncture_rt.apps.tuning.space import (ALPHA, B_D, C1, C2, GAMMA, K1, K2, K3, K_D, K_M, M_D, M_TILDE, MU, RHO, ZERO,
                                      P, Param, Patch, note2_ok, params_for, uses_p)


#: A rung "improves" only when it lowers the cost by more than this fraction (else: plateau).
MIN_GAIN: float = 0.002


class Direction(str, Enum):
    """Which way a staircase walks."""

    UP = "up"
    DOWN = "down"
    BOTH = "both"   # "increasing or decreasing": the better first rung picks the way


@dataclass(frozen=True, slots=True)
class Stair:
    """One Note 4 staircase.

    ``rungs`` are absolute values in walk order for UP/DOWN. For BOTH, rungs are
    generated from the current value by ``ratio`` (``count`` each way).
    """

    note: str
    param: Param
    direction: Direction
    rungs: tuple[float, ...] = ()
    ratio: float = 1.5
    count: int = 6

    def ladders(self, current: float) -> list[list[float]]:
        """The ladder(s) to walk from ``current``."""
        if self.direction is not Direction.BOTH:
            return [list(self.rungs)]
        # steps of log(ratio) in the parameter's unbounded coordinate: × and ÷ ratio for a
        # positive gain, logit steps for ρ, log(p − 1) for p, log(α + 0.001) for α
        y, step = self.param.to_unbounded(current), math.log(self.ratio)
        return [[self.param.from_unbounded(y + k * step) for k in range(1, self.count + 1)],
                [self.param.from_unbounded(y - k * step) for k in range(1, self.count + 1)]]


@dataclass(frozen=True, slots=True)
class Trial:
    """One scored rung."""

    note: str
    key: str
    value: float
    cost: float
    fault: str | None
    kept: bool


def _geom(start: float, ratio: float, n: int) -> tuple[float, ...]:
    return tuple(start * ratio ** k for k in range(n))


def note4_stairs(controller: str, *, m_tilde0: float, m_true: float,
                 conservative: bool = False) -> list[Stair]:
    """The staircases of Note 4 steps (2)–(7) for ``controller``, in order.

    Parameters
    ----------
    m_tilde0
        Where M̃ starts ("a very small value"), V·s²/µm.
    m_true
        The identified M = 1/(G·ωn²); the M̃ ladder ends at 2·M (TDE needs M̃ < 2M).
    conservative
        Half the step ratio (in log) of every ladder, for a real rig.
    """
    r = 0.5 if conservative else 1.0   # exponent applied to each ratio

    def ratio(x: float) -> float:
        return x ** r

    def n(k: int) -> int:
        return k if not conservative else 2 * k

    steps = max(1, math.floor(math.log(2.0 * m_true / m_tilde0) / math.log(ratio(2 ** (1 / 3))) + 1e-9))
    uses = set(params_for(controller))
    stairs = [
        Stair("(2)", M_TILDE, Direction.UP, _geom(m_tilde0, ratio(2 ** (1 / 3)), steps + 1)[1:]),
        Stair("(2)", C1, Direction.UP, _geom(1.0, ratio(1.5), n(10) + 1)[1:]),
        Stair("(2)", C2, Direction.UP, _geom(1.0, ratio(1.5), n(10) + 1)[1:]),
        Stair("(3)", RHO, Direction.DOWN, tuple(1.0 - 0.05 * k for k in range(1, 20)) if conservative else
              (0.95, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1)),
        Stair("(4)", K1, Direction.UP, _geom(0.25, ratio(2.0), n(13))),
        Stair("(4)", K2, Direction.UP, _geom(0.25, ratio(2.0), n(13))),
        Stair("(4)", K3, Direction.UP, _geom(0.25, ratio(2.0), n(13))),
        Stair("(5)", K_M, Direction.BOTH, ratio=ratio(2.0), count=n(5)),
        Stair("(5)", GAMMA, Direction.UP, _geom(1e-3, ratio(2.0), n(15))),
        Stair("(5)", MU, Direction.DOWN, _geom(1.0, 1 / ratio(2.0), n(14))),
        Stair("(6)", K_D, Direction.BOTH, ratio=ratio(1.5), count=n(5)),
        Stair("(6)", B_D, Direction.BOTH, ratio=ratio(1.5), count=n(5)),
        Stair("(6)", M_D, Direction.BOTH, ratio=ratio(1.5), count=n(5)),
        Stair("(7)", ALPHA, Direction.UP, (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0) if not conservative else
              tuple(0.05 * k for k in range(1, 21))),
    ]
    return [s for s in stairs if s.param in uses]


def paper_stairs(controller: str, *, ratio: float, count: int) -> list[Stair]:
    """The robust tune's staircases: every parameter of ``controller`` (p too where used), Note 4's order.

    Each starts from the current (the paper's) value and steps both ways (issue 19: the
    staircases start from the paper's values and step both ways), ``count`` rungs of
    ``ratio`` each way (in each parameter's unbounded coordinate, :meth:`Stair.ladders`).
    """
    params = list(params_for(controller)) + ([P] if uses_p(controller) else [])
    return [Stair("paper", p, Direction.BOTH, ratio=ratio, count=count) for p in params]


def note4_start(controller: str, base: Mapping[str, float], *, m_tilde0: float) -> Patch:
    """Note 4's starting point: step (1)'s impedance, step (2)'s c1 = c2 = 1, k = 0, small M̃.

    ρ starts just below 1 (step 3 lowers it from 1), γ at 0 (step 5 raises it), μ at
    the top of its ladder, α at 0 (step 7). k_m keeps its configured value.
    """
    uses = {p.key for p in params_for(controller)}
    start: Patch = {k: float(v) for k, v in base.items() if k in uses}
    start[M_TILDE.key] = m_tilde0
    for key, v in ((C1.key, 1.0), (C2.key, 1.0), (K1.key, ZERO), (K2.key, ZERO), (K3.key, ZERO),
                   (RHO.key, 0.99), (GAMMA.key, ZERO), (MU.key, 1.0), (ALPHA.key, 0.0)):
        if key in uses:
            start[key] = v
    return start


# the walk's knobs are keyword-only with defaults (Note 4's values); a bundle would only rename them
def walk(stairs: Sequence[Stair], start: Patch, evaluator: Evaluator, *, budget: int, batch: int = 2,
         tol: float = 0.02, backoff: int = 1, patience: int = 4,
         base: Mapping[str, float] | None = None) -> tuple[Patch, Score, list[Trial]]:
    """Walk every staircase in order from ``start``; stop early when ``budget`` candidates are used.

    Returns the patch walked to, its score and every scored rung. ``base`` supplies the
    impedance values Note 2 is checked with (rungs that break it are skipped). When the
    rung that stopped a staircase faulted (a stability edge rather than a slow rise),
    the parameter steps back ``backoff`` kept rungs from its best, so the next
    staircases do not start on the edge. A staircase also ends after ``patience``
    rungs in a row that gain less than :data:`MIN_GAIN` (a plateau), to save budget.
    """
    cur = dict(start)
    best = evaluator.score([cur])[0]
    trials: list[Trial] = [Trial("(1)", "start", math.nan, best.cost, _fault(best), True)]
    ref = {**(base or {}), **cur}
    for st in stairs:
        key = st.param.key
        ladders = st.ladders(cur[key])
        if st.direction is Direction.BOTH:
            # one rung each way; go on in the way that improved (if any)
            firsts = [(lad[0], lad) for lad in ladders if note2_ok({**cur, key: lad[0]}, ref)]
            if not firsts or evaluator.count + len(firsts) > budget:
                continue
            scores = evaluator.score([{**cur, key: v} for v, _ in firsts])
            j = min(range(len(scores)), key=lambda i: scores[i].cost)
            for (v, _), sc in zip(firsts, scores):
                trials.append(Trial(st.note, key, v, sc.cost, _fault(sc), False))
            if not scores[j].cost < best.cost:
                continue
            best = scores[j]
            cur[key] = firsts[j][0]
            trials[-len(firsts) + j] = _kept(trials[-len(firsts) + j])
            ladder = firsts[j][1][1:]
        else:
            ladder = ladders[0]
        ladder = [v for v in ladder if note2_ok({**cur, key: v}, ref)]
        kept: list[tuple[float, Score]] = [(cur[key], best)]
        i = 0
        flat = 0
        stop = False
        while i < len(ladder) and not stop and evaluator.count < budget:
            chunk = ladder[i:i + min(batch, budget - evaluator.count)]
            scores = evaluator.score([{**cur, key: v} for v in chunk])
            for v, sc in zip(chunk, scores):
                if sc.cost < best.cost:
                    flat = flat + 1 if sc.cost > best.cost * (1.0 - MIN_GAIN) else 0
                    best = sc
                    cur[key] = v
                    kept.append((v, sc))
                    trials.append(Trial(st.note, key, v, sc.cost, _fault(sc), True))
                else:
                    flat += 1
                    trials.append(Trial(st.note, key, v, sc.cost, _fault(sc), False))
                    if sc.cost > best.cost * (1.0 + tol):
                        stop = True   # degradation observed: the paper's stop
                        if backoff and sc.faulted and len(kept) > backoff:
                            # a cliff, not a slope: keep a margin of `backoff` rungs from the edge
                            cur[key], best = kept[-1 - backoff]
                            trials.append(Trial(st.note, key, cur[key], best.cost, _fault(best), True))
                        break
                if flat >= patience:
                    stop = True   # a plateau: the parameter no longer matters here
                    break
            i += len(chunk)
        # the last kept trial of a staircase is its value; the earlier ones were steps on the way
        ref = {**ref, **cur}
    return cur, best, trials


def _fault(sc: Score) -> str | None:
    w = sc.worst
    if w is None:
        return None
    return w.error and "invalid" or w.fault


def _kept(t: Trial) -> Trial:
    return Trial(t.note, t.key, t.value, t.cost, t.fault, True)

"""Stage 2: CMA-ES (the ``cma`` package, extra ``tune``) from stage 1's result.

The search runs in unbounded coordinates (log of a positive gain, logit of ρ,
log(p − 1)), so every candidate keeps 0 < ρ < 1, p > 1 and positive gains; b_d is
raised to Note 2's bound 2·√(m_d·k_d) when a candidate falls below it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from puncture_rt.core.errors import PunctureError
from puncture_rt.apps.tuning.cost import Score
from puncture_rt.apps.tuning.evaluate import Evaluator
from puncture_rt.apps.tuning.space import Param, Patch, note2_project


class OptimizerUnavailableError(PunctureError, ImportError):
    """The stage-2 optimizer is not installed."""

    exit_code = 2

    def __init__(self) -> None:
        super().__init__("tune --stage2 needs the 'cma' package: pip install 'puncture-rt[tune]'")


def _decode(params: Sequence[Param], y: Sequence[float], base: Mapping[str, float]) -> Patch:
    patch = {p.key: p.from_unbounded(float(v)) for p, v in zip(params, y)}
    return note2_project(patch, base)


def cma_stage(params: Sequence[Param], start: Patch, start_score: Score, evaluator: Evaluator, *,
              budget: int, base: Mapping[str, float], sigma0: float = 0.25,
              seed: int = 0) -> tuple[Patch, Score, int]:
    """Minimize the cost from ``start`` until ``budget`` candidates have been scored in all.

    Returns the best patch (``start`` if nothing beat it), its score, and the number of
    generations. A generation is scored only when the whole population fits the budget.
    """
    try:
        import cma
    except ImportError:
        raise OptimizerUnavailableError() from None
    x0 = [p.to_unbounded(start[p.key]) for p in params]
    es = cma.CMAEvolutionStrategy(x0, sigma0, {"seed": seed + 1, "verbose": -9, "CMA_diagonal": False})
    best, best_score, gens = dict(start), start_score, 0
    fixed = {k: v for k, v in start.items() if k not in {p.key for p in params}}
    while not es.stop():
        ys = es.ask()
        if evaluator.count + len(ys) > budget:
            break
        patches = [{**fixed, **_decode(params, y, {**base, **start})} for y in ys]
        scores = evaluator.score(patches)
        es.tell(ys, [s.cost if math.isfinite(s.cost) else 1e12 for s in scores])
        gens += 1
        for p, s in zip(patches, scores):
            if s.cost < best_score.cost:
                best, best_score = p, s
    return best, best_score, gens

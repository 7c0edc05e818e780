"""The robust tune (issue 19, item 4): from the paper's gains, on a plant set, never worse than its start.

1. The start (CONFIG's gains, the paper's in ``configs/paper-*.toml``) is scored on the
   tuning set; the chatter cap is resolved against it (:meth:`RobustEvaluator.calibrate`).
2. Staircases from the start, both ways, for every parameter of the law in Note 4's order
   (:func:`~puncture_rt.apps.tuning.staircase.paper_stairs`); each rung is kept only when it
   lowers the robust cost. While the budget lasts and a pass improved, another pass at
   the square root of the ratio.
3. Optionally CMA-ES from there (``stage2``).
4. The start and the result are scored on the held-out set, reported apart.

The result is never worse than the start on the tune's own objective by construction
(every step is kept only when it lowers the cost); :attr:`RobustResult.worse` still checks
it, and ``tune`` refuses to write a worse patch.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from puncture_rt.apps.sweep.runner import Outcome, Runner
from puncture_rt.apps.tuning.cmaes import cma_stage
from puncture_rt.apps.tuning.objective import Limits, RobustScore
from puncture_rt.apps.tuning.plants import Plant, draw_plants, read_loads
from puncture_rt.apps.tuning.robust_eval import RobustEvaluator, Trajectory
from puncture_rt.apps.tuning.robust_spec import RobustSpec
from puncture_rt.apps.tuning.space import GAMMA, M_TILDE, P, Patch, params_for, uses_p
from puncture_rt.apps.tuning.staircase import Trial, paper_stairs, walk
from puncture_rt.config.loading import LoadedConfig, resolve
from puncture_rt.config.rig import RigConfig

#: Passes of the staircases at most (each at the square root of the last one's ratio).
MAX_PASSES: int = 4


@dataclass(frozen=True, slots=True)
class RobustResult:
    """What the robust tune found, on the tuning set and on the held-out set."""

    controller: str
    spec: RobustSpec
    limits: Limits
    before: Patch
    after: Patch
    before_score: RobustScore
    after_score: RobustScore
    before_held: RobustScore
    after_held: RobustScore
    plants: tuple[Plant, ...]
    held_out: tuple[Plant, ...]
    candidates: int
    passes: int
    generations: int
    trials: list[Trial] = field(default_factory=list)

    @property
    def worse(self) -> bool:
        """The result scores worse than its start on the tune's own objective (the tuning set)."""
        return self.after_score.cost > self.before_score.cost

    @property
    def improvement(self) -> float:
        """Relative cost reduction on the tuning set, after against before (positive: better)."""
        b = self.before_score.cost
        return (b - self.after_score.cost) / b if b > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (every run of the four scores, the plant sets, every scored rung)."""
        return {"controller": self.controller, "spec": self.spec.model_dump(mode="json"),
                "limits": {"chatter_cap_V": self.limits.chatter_cap_V, "k_hat_drift_max": self.limits.k_hat_drift_max,
                           "check_k_hat": self.limits.check_k_hat, "quantile": self.limits.quantile,
                           "max_weight": self.limits.max_weight},
                "before": self.before, "after": self.after, "worse": self.worse, "improvement": self.improvement,
                "tuning": {"paper": score_dict(self.before_score), "tuned": score_dict(self.after_score)},
                "held_out": {"paper": score_dict(self.before_held), "tuned": score_dict(self.after_held)},
                "plants": [p.to_dict() for p in self.plants], "held_out_plants": [p.to_dict() for p in self.held_out],
                "candidates": self.candidates, "passes": self.passes, "generations": self.generations,
                "trials": [{"note": t.note, "key": t.key, "value": t.value, "cost": t.cost, "fault": t.fault,
                            "kept": t.kept} for t in self.trials]}


def _num(v: float) -> float | None:
    return v if math.isfinite(v) else None


def outcome_dict(o: Outcome) -> dict[str, Any]:
    """One run, JSON-ready (units in the keys)."""
    return {"run": o.rig_source, "seed": o.seed, "force_rmse_uN": _num(o.force_rmse_uN),
            "force_max_uN": _num(o.force_max_uN), "u_above_500Hz_rms_V": _num(o.u_hf_rms_V),
            "k_hat_end_um_s2": _num(o.k_hat_end), "k_hat_drift": _num(o.k_hat_drift), "fault": o.fault,
            "fault_t_s": o.fault_t_s, "error": o.error}


def score_dict(s: RobustScore) -> dict[str, Any]:
    """A robust score, JSON-ready."""
    return {"cost": s.cost, "feasible": s.feasible, "objective_uN": _num(s.objective_uN),
            "force_rmse_q_uN": _num(s.rmse_q_uN), "force_max_q_uN": _num(s.max_q_uN),
            "chatter_max_V": _num(s.chatter_max_V), "k_hat_end_um_s2": [_num(v) for v in s.k_hat_end],
            "margin_ok": s.margin_ok, "faults": s.faults, "runs": len(s.outcomes), "violations": list(s.violations),
            "outcomes": [outcome_dict(o) for o in s.outcomes], "margin": [outcome_dict(o) for o in s.margin]}


def trajectories(cfg: LoadedConfig, spec: RobustSpec, folder: Path) -> list[Trajectory]:
    """CONFIG's run with each trajectory file's scenario, its last phase stretched to ``window_s``.

    A scenario already longer than the window is cut to it (``duration_s``).
    """
    base = cfg.run.model_dump(mode="json")
    out = []
    for name in spec.trajectories:
        path = Path(name) if Path(name).is_absolute() else folder / name
        scenario = resolve(path).run.scenario.model_dump(mode="json")
        total = sum(float(ph["duration_s"]) for ph in scenario["phases"])
        cut: float | None = spec.window_s
        if spec.window_s >= total:
            scenario["phases"][-1]["duration_s"] = float(scenario["phases"][-1]["duration_s"]) + spec.window_s - total
            cut = None
        out.append(Trajectory(path.stem, {**base, "scenario": scenario}, cut))
    return out


def limits_for(spec: RobustSpec, controller: str) -> Limits:
    """The constraints of ``spec`` (the chatter cap before :meth:`RobustEvaluator.calibrate`)."""
    c = spec.constraints
    return Limits(chatter_cap_V=c.chatter_cap_V, k_hat_drift_max=c.k_hat_drift_max,
                  check_k_hat=GAMMA in params_for(controller), quantile=spec.objective.quantile,
                  max_weight=spec.objective.max_weight)


def plant_sets(spec: RobustSpec, nominal: RigConfig, loads_folder: Path) -> tuple[
        list[tuple[Plant, dict[str, Any]]], list[tuple[Plant, dict[str, Any]]]]:
    """(tuning set, held-out set), each plant with its rig patch over ``nominal``."""
    loads = read_loads(spec.plant_set.loads, loads_folder)
    tune, held = draw_plants(spec.plant_set, seed=spec.seed, tuning=spec.plants, held_out=spec.held_out,
                             loads=list(loads))
    return ([(p, p.rig_patch(nominal, loads)) for p in tune], [(p, p.rig_patch(nominal, loads)) for p in held])


def robust_evaluator(cfg: LoadedConfig, spec: RobustSpec, *, controller: str, runner: Runner, traj_dir: Path,
                     loads_dir: Path) -> tuple[RobustEvaluator, list[tuple[Plant, dict[str, Any]]]]:
    """The evaluator on the tuning set of ``spec`` and the held-out set, for ``controller`` on CONFIG's rig.

    Trajectory files are looked up in ``traj_dir``, load rigs in ``loads_dir`` (absolute names as they are).
    """
    trajs = trajectories(cfg, spec, traj_dir)
    tune_set, held = plant_sets(spec, cfg.rig, loads_dir)
    margin = spec.constraints.margin_m_tilde if M_TILDE in params_for(controller) else None
    ev = RobustEvaluator(trajectories=trajs, nominal=cfg.rig.model_dump(mode="json"), plants=tune_set,
                         controller=controller, runner=runner, limits=limits_for(spec, controller),
                         margin_factor=margin, margin_seed=spec.seed)
    return ev, held


def current_patch(cfg: LoadedConfig, controller: str) -> Patch:
    """CONFIG's values of every parameter the robust tune searches for ``controller``."""
    data = cfg.run.model_dump(mode="json")
    keys = [p.key for p in params_for(controller)] + ([P.key] if uses_p(controller) else [])
    out: Patch = {}
    for k in keys:
        node: Any = data
        for part in k.split("."):
            node = node[part]
        out[k] = float(node)
    return out


def robust_tune(cfg: LoadedConfig, ev: RobustEvaluator, held: Sequence[tuple[Plant, Mapping[str, Any]]], *, controller: str,
                spec: RobustSpec, budget: int, stage2: bool = False, batch: int = 2) -> RobustResult:
    """Tune ``controller`` from CONFIG's gains on ``ev``'s tuning set; validate on ``held`` (module docstring)."""
    before = current_patch(cfg, controller)
    before_score = ev.calibrate(before, spec.constraints.chatter_vs_start)
    st = spec.staircase
    cur, best, trials, passes, ratio = dict(before), before_score, [], 0, st.ratio
    while passes < MAX_PASSES and ev.count < budget:
        stairs = paper_stairs(controller, ratio=ratio, count=st.rungs)
        nxt, nxt_score, tr = walk(stairs, cur, ev, budget=budget, batch=batch, tol=st.tol, backoff=0,
                                  patience=st.patience, base=cur)
        trials += tr
        passes += 1
        improved = nxt_score.cost < best.cost
        if improved:
            cur, best = nxt, ev.robust([nxt])[0]
        if not improved:
            break
        ratio = math.sqrt(ratio)
    gens = 0
    if stage2 and ev.count < budget:
        params = list(params_for(controller)) + ([P] if uses_p(controller) else [])
        cma_best, _, gens = cma_stage(params, cur, best, ev, budget=budget, base=cur)
        cur, best = cma_best, ev.robust([cma_best])[0]
    after = {**before, **cur}
    before_held, after_held = ev.evaluate([before, after], held)
    return RobustResult(controller=controller, spec=spec, limits=ev.limits, before=before, after=after,
                        before_score=before_score, after_score=best, before_held=before_held, after_held=after_held,
                        plants=tuple(p for p, _ in ev.plants), held_out=tuple(p for p, _ in held),
                        candidates=ev.count, passes=passes, generations=gens, trials=trials)


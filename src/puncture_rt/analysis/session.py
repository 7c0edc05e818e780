"""The per-embryo summary of a puncture session: give-way, injection hold, retraction.

A session scenario runs its phases ``repeat`` times, one cycle per embryo
(``Scenario.repeat``, ``Phase.role``; docs/session.md, *A puncture session*). This module
cuts the RUNNING samples into those cycles and gives, per embryo, from the samples alone
(so ``simulate``, ``run`` and ``replay metrics`` compute it from the same records):

- **give-way**: the largest force of the penetration phase (µN), when (s, since the run's
  and the phase's start) and where: its depth (µm), the position there minus the position
  where the force first reached :data:`CONTACT_UN` in that phase (the chorion's surface as
  the sensor finds it; the Hertzian chorion reaches 3 µN 1–2 µm in, so the depth reads that
  much short). ``gave_way`` is False when the injection's mean force stayed above half that
  peak: the penetration ended on a force drop but the chorion held.
- **injection hold**: the position RMSE of the injection phase (µm), from the run's metrics.
- **retraction**: the RMSE of the retraction phase (µm), from the run's metrics, and the
  final error, the mean of x − x_d over the last :data:`FINAL_WINDOW_S` of the cycle's
  last retraction or settle phase (µm), with the time the settle took (s).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from puncture_rt.analysis.metrics import running_samples
from puncture_rt.config.scenario import Scenario

#: Force at which the needle is taken to touch the chorion, µN (6× the simulated sensor's 0.5 µN rms).
CONTACT_UN: float = 3.0
#: The final retraction error is the mean error over this last stretch of the cycle, s (100 samples at 10 kHz).
FINAL_WINDOW_S: float = 0.01
#: The session's target for every embryo's final retraction error, µm (issue 19, item 6).
FINAL_ERROR_MAX_UM: float = 1.0


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class EmbryoResult(_Frozen):
    """One embryo's cycle. None where the cycle has no such phase, or it did not run."""

    embryo: int
    give_way_t_s: float | None = None
    give_way_in_phase_s: float | None = None
    give_way_force_uN: float | None = None
    give_way_depth_um: float | None = None
    gave_way: bool | None = None
    injection_rmse_um: float | None = None
    retraction_rmse_um: float | None = None
    retraction_final_error_um: float | None = None
    settle_s: float | None = None


class SessionSummary(_Frozen):
    """Every embryo of a session, and how many met the final-error target."""

    embryos: list[EmbryoResult]
    final_error_max_um: float = FINAL_ERROR_MAX_UM
    gave_way: int = 0
    within_final_error: int = 0


def _phase(run: np.ndarray, idx: int) -> np.ndarray:
    return run[run["phase"] == idx]


def _give_way(ph: np.ndarray) -> dict[str, float]:
    f = ph["f_un"]
    i = int(np.argmax(f))
    touch = np.flatnonzero(f >= CONTACT_UN)
    x0 = float(ph["x_um"][touch[0]]) if len(touch) and touch[0] <= i else math.nan
    return {"give_way_t_s": float(ph["t_s"][i]), "give_way_in_phase_s": float(ph["t_s"][i] - ph["t_s"][0]),
            "give_way_force_uN": float(f[i]), "give_way_depth_um": float(ph["x_um"][i]) - x0}


def _final_error(ph: np.ndarray) -> float:
    t = ph["t_s"]
    tail = ph[t > t[-1] - FINAL_WINDOW_S + 1e-12]
    return float(np.mean(tail["x_um"] - tail["x_ref_um"]))


def _rmse(phases: dict[str, Any], name: str) -> float | None:
    block = phases.get(name)
    return None if block is None else block["position"]["rmse_um"]


def _embryo(k: int, run: np.ndarray, scenario: Scenario, names: list[str], phases: dict[str, Any]) -> EmbryoResult:
    n = len(scenario.phases)
    out: dict[str, Any] = {"embryo": k + 1}
    peak = math.nan
    last_ret: np.ndarray | None = None
    for j, p in enumerate(scenario.phases):
        idx = k * n + j
        ph = _phase(run, idx)
        if not len(ph):
            continue
        if p.role == "penetration":
            out.update(_give_way(ph))
            peak = out["give_way_force_uN"]
        elif p.role == "injection":
            out["injection_rmse_um"] = _rmse(phases, names[idx])
            if peak == peak:
                out["gave_way"] = bool(float(np.mean(ph["f_un"])) < 0.5 * peak)
        elif p.role == "retraction":
            out["retraction_rmse_um"] = _rmse(phases, names[idx])
            last_ret = ph
        elif p.role == "settle":
            out["settle_s"] = float(ph["t_s"][-1] - ph["t_s"][0])  # first to last sample of the settle, s
            last_ret = ph
    if last_ret is not None:
        out["retraction_final_error_um"] = _final_error(last_ret)
    return EmbryoResult.model_validate(out)


def session_summary(samples: np.ndarray, phase_names: list[str], scenario: Scenario,
                    phases: dict[str, Any]) -> SessionSummary | None:
    """The per-embryo summary of a run's samples, or None when the scenario has no penetration role.

    Parameters
    ----------
    samples
        The recorded samples (any states; only RUNNING ones count).
    phase_names
        Phase names by index (``Scenario.run_phases``).
    scenario
        The run's scenario: its cycle (``phases``, their ``role``) and ``repeat``.
    phases
        The per-phase metrics (:func:`~puncture_rt.analysis.metrics.summarize`'s ``"phases"``),
        whose position RMSE the summary takes for the injection and the retraction.
    """
    if not any(p.role == "penetration" for p in scenario.phases):
        return None
    run = running_samples(samples)
    embryos = [_embryo(k, run, scenario, phase_names, phases) for k in range(scenario.repeat)]
    embryos = [e for e in embryos if e.give_way_force_uN is not None]  # cycles that did not start are left out
    ok = sum(1 for e in embryos if e.retraction_final_error_um is not None
             and abs(e.retraction_final_error_um) <= FINAL_ERROR_MAX_UM)
    return SessionSummary(embryos=embryos, gave_way=sum(1 for e in embryos if e.gave_way),
                          within_final_error=ok)

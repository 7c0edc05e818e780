"""The robust tune's spec: its plant set, trajectories, window, objective and hard constraints (issue 19, item 4).

A TOML file (``configs/tuned/robust-spec.toml``; ``tune --spec FILE``) or, without one,
these defaults. File names in it are relative to the spec file; without a file, the
trajectories are looked up beside CONFIG and the loads beside CONFIG's rig file, which is
where the repository keeps them (``configs/paper-*.toml``, ``hal/sim-*.toml``).

Example (the defaults)::

    seed = 0                 # draws the plant sets
    plants = 12              # tuning set
    held_out = 12            # validation set, disjoint from the tuning set
    window_s = 20.0          # each run: the scenario's last phase stretched to this length
    trajectories = ["paper-cosine.toml", "paper-compound.toml"]

    [plant_set]
    resonance_hz = [80.0, 160.0]
    membrane_stiffness_scale = [0.7, 1.3]
    sensor_noise_scale = [1.0, 3.0]
    loads = ["sim.toml", "sim-load-constant.toml", ...]

    [objective]
    quantile = 1.0           # 1.0: the worst case over plant × trajectory
    max_weight = 0.2         # cost = Q(f RMSE) + max_weight·Q(f MAX), µN

    [constraints]
    chatter_cap_V = 3.0
    chatter_vs_start = 1.0
    k_hat_drift_max = 0.05
    margin_m_tilde = 1.5
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import Field, model_validator

from puncture_rt.config._base import LocatedValueError, Model, read_toml, validate
from puncture_rt.config.scenario import DURATION_MAX_S

Bounds = Annotated[list[Annotated[float, Field(gt=0.0, le=1e6)]], Field(min_length=2, max_length=2)]

#: The rigs of issue 19 item 5 whose load, disturbance and hysteresis tables make the plant set's loads.
DEFAULT_LOADS: tuple[str, ...] = ("sim.toml", "sim-load-constant.toml", "sim-load-increasing.toml",
                                  "sim-dist-force.toml", "sim-dist-friction.toml", "sim-dist-drift.toml",
                                  "sim-hysteresis-wide.toml")


class PlantSet(Model):
    """The ranges the plants are drawn from (a Latin hypercube; the loads taken in turn)."""

    resonance_hz: Bounds = Field([80.0, 160.0], description="first stage resonance, Hz [lo, hi]")
    membrane_stiffness_scale: Bounds = Field([0.7, 1.3], description="k_e of the membrane × [lo, hi]")
    sensor_noise_scale: Bounds = Field([1.0, 3.0], description="force and position sensor noise × [lo, hi]")
    loads: list[str] = Field(list(DEFAULT_LOADS), min_length=1, max_length=64,
                             description="rig files whose [sim.load], [sim.disturbance], [sim.hysteresis] a plant takes")

    @model_validator(mode="after")
    def _ordered(self) -> "PlantSet":
        for name in ("resonance_hz", "membrane_stiffness_scale", "sensor_noise_scale"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise LocatedValueError(name, f"must be [lo, hi] with lo ≤ hi (got [{lo:g}, {hi:g}])")
        return self


class Objective(Model):
    """cost = Q_q(force RMSE) + max_weight·Q_q(force MAX) over plant × trajectory, µN."""

    quantile: float = Field(1.0, ge=0.5, le=1.0, description="q: 1 is the worst case; else a high quantile")
    max_weight: float = Field(0.2, ge=0.0, le=100.0, description="weight of the force MAX, µN per µN")


class Constraints(Model):
    """Hard constraints: a candidate that breaks one is infeasible, whatever its accuracy."""

    chatter_cap_V: float = Field(3.0, gt=0.0, le=1e3, description="largest rms of u above 500 Hz on any run, V "
                                 "(without chatter_vs_start, or when the start finishes no run)")
    chatter_vs_start: float | None = Field(1.0, gt=0.0, le=100.0,
                                           description="the cap is this × the start's worst chatter on the tuning set")
    k_hat_drift_max: float = Field(0.05, gt=0.0, le=1e3,
                                   description="k̂ settled: its change over the last quarter of a run / k̂(end)")
    margin_m_tilde: float = Field(1.5, ge=1.0, le=10.0,
                                  description="stable (no fault) on the nominal rig with M̃ × this")


class Staircase(Model):
    """The staircases: from the starting (paper's) values, both ways, then again at a finer ratio."""

    ratio: float = Field(1.5, gt=1.0, le=10.0, description="first pass: each rung × or ÷ this (logit/log steps "
                                                           "for ρ, p, α)")
    rungs: int = Field(6, ge=1, le=50, description="rungs each way")
    patience: int = Field(3, ge=1, le=50, description="rungs in a row gaining < 0.2 % that end a staircase")
    tol: float = Field(0.0, ge=0.0, le=1.0, description="relative rise that stops a staircase (0: the first worse rung)")


class RobustSpec(Model):
    """The whole spec (module docstring)."""

    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of the plant draws")
    plants: int = Field(12, ge=1, le=1000, description="plants in the tuning set")
    held_out: int = Field(12, ge=1, le=1000, description="plants in the held-out validation set")
    window_s: float = Field(20.0, gt=0.0, le=DURATION_MAX_S, description="length of each run, s (≥ 20 s by issue 19)")
    trajectories: list[str] = Field(["paper-cosine.toml", "paper-compound.toml"], min_length=1, max_length=16,
                                    description="run files whose [scenario] each plant runs")
    plant_set: PlantSet = PlantSet()
    objective: Objective = Objective()
    constraints: Constraints = Constraints()
    staircase: Staircase = Staircase()


def load_robust_spec(path: str | Path | None) -> RobustSpec:
    """The spec in ``path`` (ConfigError naming file and field), or the defaults with None."""
    if path is None:
        return RobustSpec()
    return validate(RobustSpec, read_toml(path), source=path)

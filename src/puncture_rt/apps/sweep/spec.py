"""The sweep file (``configs/sweeps/*.toml``): which runs a parameter sweep makes.

A sweep varies dotted keys of the run file (``gains.k1``, ``impedance.k_d``; tables
only, not list items) and of the rig file (prefixed
``rig.``, e.g. ``rig.sim.stage.resonance_hz``, ``rig.sim.environment.k_e``,
``rig.sim.load.kind``, ``rig.sim.force_sensor.noise_rms``) over a grid, random draws or
a Latin hypercube, times a list of controllers, times a list of seeds. One derived key,
``gains.M_tilde_over_M``, sets M̃ as a multiple of each run's true M = 1/(G·ωn²) after
the rig keys are applied (the stability map of docs/stability-map.md).

Example::

    run = "../paper-cosine.toml"      # relative to this file
    controllers = ["aretdic", "tdic"]
    duration_s = 2.0
    seeds = [0, 1]
    sampling = "grid"                 # grid | random | lhs

    [params."gains.M_tilde_over_M"]
    values = [0.25, 0.5, 1.0]

    [params."rig.sim.stage.resonance_hz"]
    min = 120.0
    max = 200.0
    steps = 3                         # grid only; random/lhs draw in [min, max]
"""

from __future__ import annotations

import itertools
import math
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from puncture_rt.config._base import LocatedValueError, Model, read_toml, validate
from puncture_rt.config import laws
from puncture_rt.config.numbers import RUNS_MAX, SEED_MAX, SEEDS_MAX, DurationS, Seed, number_problem
from puncture_rt.core.errors import ConfigError

#: The derived key: M̃ as a multiple of the rig's true M (after the rig keys are applied).
M_RATIO_KEY: str = "gains.M_tilde_over_M"
#: Prefix of keys that address the rig file rather than the run file.
RIG_PREFIX: str = "rig."

Value = float | int | bool | str


class Sampling(str, Enum):
    """How the points of the parameter space are chosen."""

    GRID = "grid"      # every combination of the axes' values
    RANDOM = "random"  # ``samples`` independent uniform draws
    LHS = "lhs"        # a Latin hypercube of ``samples`` points (one per stratum of every axis)


class Axis(Model):
    """One swept key: explicit ``values``, or a range ``min``..``max`` (``steps`` points on a grid)."""

    values: list[Value] | None = Field(None, min_length=1, description="the values (any sampling)")
    min: float | None = Field(None, description="lower end of the range")
    max: float | None = Field(None, description="upper end of the range")
    steps: int | None = Field(None, ge=2, le=10_000, description="grid points over min..max (grid only)")
    scale: Literal["linear", "log"] = Field("linear", description="spacing or draw density over min..max")
    integer: bool = Field(False, description="round min..max values to integers (e.g. sim.substeps)")

    @model_validator(mode="after")
    def _shape(self) -> "Axis":
        if self.values is not None:
            if self.min is not None or self.max is not None or self.steps is not None:
                raise ValueError("give either values or min/max, not both")
            return self
        if self.min is None or self.max is None:
            raise ValueError("needs values, or both min and max")
        if not (math.isfinite(self.min) and math.isfinite(self.max)) or not self.min < self.max:
            raise ValueError(f"min must be below max (got {self.min!r}, {self.max!r})")
        if self.scale == "log" and not self.min > 0:
            raise ValueError(f"scale 'log' needs min > 0 (got {self.min!r})")
        if self.integer and math.floor(self.max) < math.ceil(self.min):
            raise ValueError(f"integer: no integer between {self.min!r} and {self.max!r}")
        return self

    @property
    def grid_size(self) -> int:
        """How many grid values :meth:`grid` gives (without building them)."""
        return len(self.values) if self.values is not None else int(self.steps or 0)

    def grid(self) -> list[Value]:
        """The grid values (``steps`` points over min..max, ends included)."""
        if self.values is not None:
            return list(self.values)
        assert self.min is not None and self.max is not None and self.steps is not None
        if self.scale == "log":
            pts = np.geomspace(self.min, self.max, self.steps)
        else:
            pts = np.linspace(self.min, self.max, self.steps)
        return [self._num(float(v)) for v in pts]

    def _num(self, v: float) -> Value:
        return int(round(v)) if self.integer else v

    def at(self, u: float) -> Value:
        """The value at the unit-interval coordinate ``u`` ∈ [0, 1)."""
        if self.values is not None:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        assert self.min is not None and self.max is not None
        if self.integer:   # each integer in min..max equally likely
            lo, hi = math.ceil(self.min), math.floor(self.max)
            return min(lo + int(u * (hi - lo + 1)), hi)
        if self.scale == "log":
            return float(math.exp(math.log(self.min) + u * (math.log(self.max) - math.log(self.min))))
        return float(self.min + u * (self.max - self.min))

    def extremes(self) -> list[Value]:
        """Values that exercise the range (to check them against the schema up front)."""
        if self.values is not None:
            return list(self.values)
        assert self.min is not None and self.max is not None
        if self.integer:
            return [math.ceil(self.min), math.floor(self.max)]
        return [self.min, self.max]


class Seeds(Model):
    """``count`` consecutive rig seeds from ``start``."""

    count: int = Field(..., ge=1, le=SEEDS_MAX, description="number of seeds")
    start: int = Field(0, ge=0, le=SEED_MAX, description="first seed")

    @model_validator(mode="after")
    def _int64(self) -> "Seeds":
        if self.start + self.count - 1 > SEED_MAX:
            raise ValueError(f"the last seed, start + count - 1, must be ≤ {SEED_MAX} (int64)")
        return self


class SweepSpec(Model):
    """A sweep file; see the module docstring."""

    schema_version: int = Field(1, ge=1, le=1, description="sweep-file format version")
    run: str = Field(..., min_length=1, description="run file, relative to the sweep file")
    rig: str | None = Field(None, description="rig file, relative to the sweep file (default: the run's rig)")
    controllers: list[str] | None = Field(None, min_length=1,
                                          description="controllers, registered laws (default: the run's)")
    duration_s: DurationS | None = Field(None, description="scenario seconds per run, ≤ 24 h (default: all of it)")
    seeds: Annotated[list[Seed], Field(min_length=1, max_length=SEEDS_MAX)] | Seeds = Field(
        default_factory=lambda: [0], description="rig seeds (int64 ≥ 0): a list or {count, start}")
    sampling: Sampling = Field(Sampling.GRID, description="grid, random or lhs")
    samples: int | None = Field(None, ge=1, le=1_000_000, description="points to draw (random, lhs)")
    sampler_seed: int = Field(0, ge=0, description="seed of the random / Latin-hypercube draws")
    params: dict[str, Axis] = Field(default_factory=dict, description="swept keys and their axes")
    max_runs: int = Field(100_000, ge=1, le=RUNS_MAX, description="refuse a sweep with more runs than this")

    @model_validator(mode="before")
    @classmethod
    def _seed_items(cls, data: Any) -> Any:
        # one line naming the item (pydantic's union error would name both alternatives)
        seeds = data.get("seeds") if isinstance(data, dict) else None
        if isinstance(seeds, list):
            for i, v in enumerate(seeds):
                why = number_problem(v, integer=True, ge=0, le=SEED_MAX)
                if why is not None:
                    raise LocatedValueError(f"seeds[{i}]", f"a seed is an int64 ≥ 0: {why} (got {v!r})")
        return data

    @field_validator("controllers")
    @classmethod
    def _registered(cls, v: list[str] | None) -> list[str] | None:
        if v is None:
            return v
        for i, name in enumerate(v):
            try:
                laws.get(name)
            except laws.LawError as exc:
                raise LocatedValueError(f"[{i}]", exc.rule) from None
        return v

    @model_validator(mode="after")
    def _consistent(self) -> "SweepSpec":
        if isinstance(self.seeds, list) and (not self.seeds or any(s < 0 for s in self.seeds)):
            raise ValueError("seeds must be a non-empty list of seeds ≥ 0")
        for key, axis in self.params.items():
            if not key or any(not p for p in key.split(".")):
                raise ValueError(f"params: {key!r} is not a dotted key")
            if key in ("seed", "controller"):
                raise ValueError(f"params: {key!r} is set by 'seeds' / 'controllers', not swept as a param")
            if self.sampling is Sampling.GRID and axis.values is None and axis.steps is None:
                raise ValueError(f"params.{key}: a grid over min..max needs steps")
            if self.sampling is not Sampling.GRID and axis.steps is not None:
                raise ValueError(f"params.{key}: steps is for sampling = 'grid'; {self.sampling.value} draws "
                                 "'samples' points")
        if self.sampling is not Sampling.GRID and self.samples is None:
            raise ValueError(f"sampling = '{self.sampling.value}' needs samples (the number of points)")
        if self.sampling is Sampling.GRID and self.samples is not None:
            raise ValueError("samples is for random/lhs; a grid has every combination")
        ratio = self.params.get(M_RATIO_KEY)
        for v in (ratio.extremes() if ratio is not None else []):
            why = number_problem(v, gt=0.0)
            if why is not None:
                raise LocatedValueError(f"params.{M_RATIO_KEY}", f"must be > 0 and finite (got {v!r}: {why})")
        # sized before anything is allocated: a 3 × 10,000 grid is 10^12 points, never built
        if self.run_count > self.max_runs:
            raise LocatedValueError("max_runs", f"the sweep makes {self.run_count} runs, more than "
                                    f"max_runs = {self.max_runs}")
        return self

    @property
    def point_count(self) -> int:
        """How many points :meth:`points` gives, computed without building them."""
        if not self.params:
            return 1
        if self.sampling is Sampling.GRID:
            return math.prod(a.grid_size for a in self.params.values())
        return int(self.samples or 0)

    @property
    def run_count(self) -> int:
        """Points × controllers × seeds (the controllers default to the run file's one)."""
        seeds = self.seeds.count if isinstance(self.seeds, Seeds) else len(self.seeds)
        return self.point_count * len(self.controllers or [None]) * seeds

    @property
    def seed_list(self) -> list[int]:
        """The seeds, as a list."""
        if isinstance(self.seeds, Seeds):
            return list(range(self.seeds.start, self.seeds.start + self.seeds.count))
        return list(self.seeds)

    def points(self) -> list[dict[str, Value]]:
        """The points of the parameter space, in a fixed order ({} once when nothing is swept)."""
        keys = list(self.params)
        axes = [self.params[k] for k in keys]
        if not keys:
            return [{}]
        if self.sampling is Sampling.GRID:
            return [dict(zip(keys, combo)) for combo in itertools.product(*(a.grid() for a in axes))]
        assert self.samples is not None
        n = self.samples
        rng = np.random.default_rng(self.sampler_seed)
        if self.sampling is Sampling.RANDOM:
            u = rng.random((n, len(keys)))
        else:  # one draw inside each of n strata per axis, strata shuffled independently per axis
            u = np.empty((n, len(keys)))
            for j in range(len(keys)):
                u[:, j] = (rng.permutation(n) + rng.random(n)) / n
        return [{k: axes[j].at(float(u[i, j])) for j, k in enumerate(keys)} for i in range(n)]


def split_point(point: dict[str, Value]) -> tuple[dict[str, Any], dict[str, Any], float | None]:
    """(run-file patch, rig-file patch, M̃/M or None) of one point."""
    run: dict[str, Any] = {}
    rig: dict[str, Any] = {}
    ratio: float | None = None
    for k, v in point.items():
        if k == M_RATIO_KEY:
            ratio = float(v)
        elif k.startswith(RIG_PREFIX):
            rig[k[len(RIG_PREFIX):]] = v
        else:
            run[k] = v
    return run, rig, ratio


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file (ConfigError naming the file and field on any failure)."""
    return validate(SweepSpec, read_toml(path), source=path)


def relative_to(spec_path: str | Path, name: str) -> Path:
    """A path named in the sweep file, relative to that file (absolute paths as they are)."""
    p = Path(name)
    return p if p.is_absolute() else Path(spec_path).parent / p

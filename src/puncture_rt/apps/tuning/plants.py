"""The robust tune's plant sets: drawn from the spec's seed, the held-out set disjoint from the tuning set.

Each plant is the nominal rig with its stage resonance, membrane stiffness k_e and both
sensors' noise rms set within the spec's ranges (a Latin hypercube: every range is
covered evenly, its ends included in the strata), and the load, disturbance and
hysteresis tables of one of the spec's load rigs (taken in turn, from a random start).
The tuning set is stream 0 of the seed, the held-out set stream 1; a held-out plant equal
to a tuning plant is redrawn.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.config.loading import load_rig
from puncture_rt.config.rig import RigConfig
from puncture_rt.core.errors import ConfigError
from puncture_rt.apps.tuning.robust_spec import PlantSet

#: The rig tables a load file contributes (the rest of a plant is the nominal rig's).
LOAD_TABLES: tuple[str, ...] = ("load", "disturbance", "hysteresis")


@dataclass(frozen=True, slots=True)
class Load:
    """One load of the plant set: its label and the ``sim.*`` tables it sets."""

    label: str
    tables: Mapping[str, Mapping[str, Any]]


@dataclass(frozen=True, slots=True)
class Plant:
    """One plant of a set.

    Attributes
    ----------
    name
        ``tune-03`` / ``held-07``: a label in the report.
    resonance_hz
        First stage resonance, Hz.
    k_e_scale, noise_scale
        Membrane stiffness and sensor noise, × the nominal rig's.
    load
        Label of the load rig (its file name).
    seed
        The simulated rig's seed for this plant.
    """

    name: str
    resonance_hz: float
    k_e_scale: float
    noise_scale: float
    load: str
    seed: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)

    def rig_patch(self, nominal: RigConfig, loads: Mapping[str, Load]) -> dict[str, Any]:
        """Dotted rig keys that turn ``nominal`` into this plant (a sweep task's ``rig_patch``)."""
        sim = nominal.sim
        if sim is None:
            raise ConfigError(source="<tune>", field="rig.sim", rule="the robust tune needs a simulated nominal rig")
        patch: dict[str, Any] = {f"sim.{t}": dict(v) for t, v in loads[self.load].tables.items()}
        patch["sim.stage.resonance_hz"] = self.resonance_hz
        patch["sim.environment.k_e"] = sim.environment.k_e * self.k_e_scale
        patch["sim.force_sensor.noise_rms"] = sim.force_sensor.noise_rms * self.noise_scale
        patch["sim.position_sensor.noise_rms"] = sim.position_sensor.noise_rms * self.noise_scale
        return patch


def read_loads(names: Sequence[str], folder: Path) -> dict[str, Load]:
    """Each load rig file (relative to ``folder``), read and validated; keyed by its label (the file name)."""
    out: dict[str, Load] = {}
    for name in names:
        path = Path(name) if Path(name).is_absolute() else folder / name
        if not path.is_file():
            raise ConfigError(source=path, field="plant_set.loads", rule=f"no such rig file ({name!r})")
        rig = load_rig(path)
        if rig.sim is None:
            raise ConfigError(source=path, field="plant_set.loads", rule="must be a simulated rig (backend sim)")
        data = rig.sim.model_dump(mode="json")
        out[path.name] = Load(path.name, {t: data[t] for t in LOAD_TABLES})
    return out


def _lhs(rng: np.random.Generator, n: int, lo: float, hi: float) -> np.ndarray:
    """n values in [lo, hi], one in each of n equal strata, in random order."""
    u = (rng.permutation(n) + rng.random(n)) / n
    return lo + (hi - lo) * u


def _draw(ps: PlantSet, n: int, rng: np.random.Generator, prefix: str, loads: Sequence[str]) -> list[Plant]:
    fn = _lhs(rng, n, *ps.resonance_hz)
    ke = _lhs(rng, n, *ps.membrane_stiffness_scale)
    noise = _lhs(rng, n, *ps.sensor_noise_scale)
    first = int(rng.integers(len(loads)))
    seeds = rng.integers(0, 2**31 - 1, size=n)
    return [Plant(f"{prefix}-{i:02d}", round(float(fn[i]), 3), round(float(ke[i]), 4), round(float(noise[i]), 4),
                  loads[(first + i) % len(loads)], int(seeds[i])) for i in range(n)]


def draw_plants(ps: PlantSet, *, seed: int, tuning: int, held_out: int,
                loads: Sequence[str]) -> tuple[list[Plant], list[Plant]]:
    """(tuning set, held-out set) from ``seed``; no held-out plant equals a tuning plant."""
    tune = _draw(ps, tuning, np.random.default_rng([seed, 0]), "tune", loads)
    seen = {(p.resonance_hz, p.k_e_scale, p.noise_scale, p.load) for p in tune}
    rng = np.random.default_rng([seed, 1])
    held = _draw(ps, held_out, rng, "held", loads)
    for _ in range(100):   # a collision of continuous draws is all but impossible; redraw if one happens
        if not any((p.resonance_hz, p.k_e_scale, p.noise_scale, p.load) in seen for p in held):
            break
        held = _draw(ps, held_out, rng, "held", loads)
    return tune, held

"""Physics of the simulated rig (``[sim]`` of a rig file). Units: µm, µN, V, s, kg.

With mass in kg, force in µN and acceleration in µm/s² the SI relation F = m·a holds
unchanged (1 kg·µm/s² = 1 µN), so m is in kg and k in µN/µm (= N/m).
The sources and reasoning of every default are in ``hal/sim.toml`` and ``docs/sim.md``.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Literal

from pydantic import Field, model_validator

from puncture_rt.config._base import Model
from puncture_rt.core.compile.jit import njit


class Stage(Model):
    """Piezo stage, eq. (1): m·ẍ + b·ẋ + k·x = T_em·(u − h) − f_e − g_load."""

    mass_kg: float = Field(0.1, gt=0.0, le=1e3, description="moving mass m, kg (the 0.1 kg device)")
    static_gain_um_per_V: float = Field(1.0, gt=0.0, description="G = T_em/k, µm per piezo volt")
    resonance_hz: float = Field(100.0, gt=0.0, le=1e6, description="first resonance with the device mounted, Hz (docs/sim.md)")
    damping_ratio: float = Field(0.05, gt=0.0, lt=1.0, description="ζ of the first mode")

    @property
    def k_uN_per_um(self) -> float:
        """Stiffness k, µN/µm (= N/m)."""
        return self.mass_kg * (2.0 * math.pi * self.resonance_hz) ** 2

    @property
    def b_uN_s_per_um(self) -> float:
        """Damping b, µN·s/µm."""
        return 2.0 * self.damping_ratio * self.mass_kg * 2.0 * math.pi * self.resonance_hz

    @property
    def T_em_uN_per_V(self) -> float:
        """Electromechanical coefficient T_em, µN/V."""
        return self.k_uN_per_um * self.static_gain_um_per_V

    def M_true(self, extra_mass_kg: float = 0.0) -> float:
        """The plant's true M = m/T_em, V·s²/µm, to compare with M̃ (docs/reading-decisions.md §1)."""
        return (self.mass_kg + extra_mass_kg) / self.T_em_uN_per_V


class BoucWen(Model):
    """Bouc–Wen hysteresis in the voltage domain: ḣ = A·u̇ − β·|u̇|·h − γ·u̇·|h| (n = 1)."""

    enabled: bool = Field(True, description="include hysteresis")
    A: float = Field(0.3, ge=0.0, description="A, dimensionless")
    beta: float = Field(0.02, ge=0.0, description="β, 1/V")
    gamma: float = Field(0.01, description="γ, 1/V")


class AmplifierDynamics(Model):
    """Amplifier small-signal bandwidth and slew rate (capacitive load)."""

    enabled: bool = Field(True, description="model bandwidth and slew (False: ideal amplifier, output = gain·input)")
    bandwidth_hz: float = Field(5000.0, gt=0.0, description="−3 dB bandwidth, Hz")
    slew_V_per_s: float = Field(3.0e5, gt=0.0, description="slew-rate limit, V/s")


class Membrane(Model):
    """Hunt–Crossley contact, eq. (4): f = k_e·δⁿ + b_e·δⁿ·ẋ for δ = x − x_e > 0, else 0."""

    kind: Literal["membrane"] = "membrane"
    k_e: float = Field(0.5, gt=0.0, le=1e6, description="k_e, µN/µmⁿ")
    b_e: float = Field(1.0e-4, ge=0.0, description="b_e, µN·s/µmⁿ⁺¹")
    n: float = Field(1.5, gt=0.0, le=5.0, description="n (0 < n ≤ 5: δⁿ must stay a float)")
    x_e_um: float = Field(0.0, description="contact (equilibrium) position x_e, µm")


#: Largest relative spread of a dish's chorion strength or stiffness: beyond ±90 % a draw
#: could be near zero (an embryo that gives way on touch, or no chorion at all).
SPREAD_MAX: float = 0.9
#: Most embryos in a dish (each takes two floats of the plant's parameters).
DISH_MAX: int = 1000


class EmbryoDish(Model):
    """A dish of embryos that differ: each drawn once from the run's seed, one after another under the needle.

    Embryo i has ``puncture_force_uN·(1 + a_i)`` and ``k_e·(1 + b_i)``, with a_i, b_i uniform in
    ±``chorion_strength_spread`` and ±``stiffness_spread``, drawn from their own generator
    (``numpy.random.default_rng([seed, 1])``: the sensor noise's stream is unchanged). The next
    embryo is put under the needle once the chorion has given way and the needle has come out,
    ``clearance_um`` behind the surface x_e (the dish moves on); after the last, the first again.
    """

    count: int = Field(20, ge=1, le=DISH_MAX, description="embryos in the dish")
    chorion_strength_spread: float = Field(0.3, ge=0.0, le=SPREAD_MAX,
                                           description="relative spread of the puncture force: ±this fraction")
    stiffness_spread: float = Field(0.3, ge=0.0, le=SPREAD_MAX,
                                    description="relative spread of the chorion's k_e: ±this fraction")
    clearance_um: float = Field(5.0, gt=0.0, le=1e4,
                                description="the next embryo comes once the needle is this far behind x_e, µm")


class Embryo(Model):
    """Zebrafish embryo: HC contact on the chorion, which gives way at a puncture force."""

    kind: Literal["embryo"] = "embryo"
    k_e: float = Field(1.4, gt=0.0, le=1e6, description="chorion k_e, µN/µmⁿ")
    b_e: float = Field(2.0e-4, ge=0.0, description="chorion b_e, µN·s/µmⁿ⁺¹")
    n: float = Field(1.5, gt=0.0, le=5.0, description="n (0 < n ≤ 5: δⁿ must stay a float)")
    x_e_um: float = Field(0.0, description="contact position x_e, µm")
    puncture_force_uN: float = Field(650.0, gt=0.0, description="chorion gives way above this force, µN")
    puncture_depth_min_um: float = Field(20.0, ge=0.0, description="and only past this depth, µm")
    residual_fraction: float = Field(0.15, ge=0.0, le=1.0,
                                     description="after puncture, force is this fraction of the intact HC force")
    friction_uN: float = Field(15.0, ge=0.0, description="needle–yolk sliding friction after puncture, µN")
    dish: EmbryoDish | None = Field(None, description="a dish of embryos that differ, one after another "
                                                      "(none: the one embryo above)")

    def dish_draws(self, seed: int) -> list[tuple[float, float]]:
        """(k_e µN/µmⁿ, puncture force µN) of each embryo in the dish, drawn from ``seed``; [] without a dish."""
        d = self.dish
        if d is None:
            return []
        import numpy as np  # only a dish needs a generator here

        rng = np.random.default_rng([int(seed), 1])
        a = rng.uniform(-d.chorion_strength_spread, d.chorion_strength_spread, d.count)
        b = rng.uniform(-d.stiffness_spread, d.stiffness_spread, d.count)
        return [(self.k_e * (1.0 + float(bi)), self.puncture_force_uN * (1.0 + float(ai))) for ai, bi in zip(a, b)]


class LoadKind(str, Enum):
    """Extra mass on the puncture rod (Table II)."""

    NONE = "none"
    CONSTANT = "constant"
    INCREASING = "increasing"


class Load(Model):
    """Load on the rod: none, constant, or growing linearly (the water-fed sponge)."""

    kind: LoadKind = Field(LoadKind.NONE, description="load type")
    mass_kg: float = Field(0.022, ge=0.0, description="constant load, kg (Table II: 0.022)")
    start_kg: float = Field(0.005, ge=0.0, description="increasing load at t = 0, kg")
    end_kg: float = Field(0.011, ge=0.0, description="increasing load at t = ramp_s, kg")
    ramp_s: float = Field(6.0, gt=0.0, description="time the increasing load takes, s")
    gravity_axis: bool = Field(False, description="the needle axis is vertical: the load's weight acts on it")

    def mass_at(self, t_s: float) -> float:
        """Extra mass at time t, kg."""
        if self.kind is LoadKind.NONE:
            return 0.0
        if self.kind is LoadKind.CONSTANT:
            return self.mass_kg
        return ramp_mass_kg(self.start_kg, self.end_kg, self.ramp_s, t_s)


@njit
def ramp_mass_kg(start_kg: float, end_kg: float, ramp_s: float, t_s: float) -> float:
    """The increasing load at time ``t_s``: linear from ``start_kg`` to ``end_kg`` over ``ramp_s``, kg.

    A kernel (:mod:`puncture_rt.core.compile.jit`): the simulated plant calls it on its hot path.
    """
    frac = t_s / ramp_s
    if 0.0 > frac:  # min(max(frac, 0), 1) with Python's tie rules
        frac = 0.0
    if 1.0 < frac:
        frac = 1.0
    return start_kg + (end_kg - start_kg) * frac


class Disturbance(Model):
    """What acts on the stage besides the command and the contact (the paper's lumped f_id of eq. 1).

    Every term is zero by default, so a rig file without ``[sim.disturbance]`` computes what
    it did before. Stage, eq. (1) with these terms::

        m·ẍ + b·ẋ + k·x = g(t)·T_em·(u − h) − f_e − w + f_d(t) − f_c·sat(ẋ/ε)

    with ``f_d(t) = force_bias_uN + force_amplitude_uN·sin(2π·force_freq_hz·t)`` (+x: towards
    the membrane), ``g(t) = 1 + gain_drift_frac·(1 − exp(−t/gain_drift_tau_s))`` the piezo's
    gain as the stack warms, and ``f_c`` Coulomb friction in the rod's guide (ε = 1 µm/s).
    The force sensor measures the contact force only: none of these is seen directly.
    """

    force_bias_uN: float = Field(0.0, ge=-1e6, le=1e6,
                                 description="constant force on the stage, +x towards the membrane, µN")
    force_amplitude_uN: float = Field(0.0, ge=0.0, le=1e6, description="amplitude of a sinusoidal stage force, µN")
    force_freq_hz: float = Field(5.0, gt=0.0, le=2e3, description="frequency of the sinusoidal stage force, Hz")
    gain_drift_frac: float = Field(0.0, gt=-0.5, lt=0.5,
                                   description="relative change of the piezo gain T_em once warm (0.03: +3 %)")
    gain_drift_tau_s: float = Field(60.0, gt=0.0, description="time constant of the gain drift (warm-up), s")
    coulomb_friction_uN: float = Field(0.0, ge=0.0, le=1e6, description="Coulomb friction on the stage, µN")

    @property
    def active(self) -> bool:
        """Any term is non-zero (the plant skips them all otherwise)."""
        return (self.force_bias_uN != 0.0 or self.force_amplitude_uN != 0.0 or self.gain_drift_frac != 0.0
                or self.coulomb_friction_uN != 0.0)

    def gain_factor(self, t_s: float) -> float:
        """g(t): the piezo gain at ``t_s`` relative to the cold stack's, dimensionless."""
        return gain_factor(self.gain_drift_frac, self.gain_drift_tau_s, t_s)


@njit
def gain_factor(drift_frac: float, tau_s: float, t_s: float) -> float:
    """g(t) = 1 + drift_frac·(1 − exp(−t/τ)): the warming stack's piezo gain, relative (a kernel)."""
    return 1.0 + drift_frac * (1.0 - math.exp(-t_s / tau_s))


class SensorModel(Model):
    """Analog sensor chain: first-order bandwidth, delay in samples, white noise."""

    bandwidth_hz: float = Field(..., gt=0.0, description="first-order bandwidth, Hz")
    delay_samples: int = Field(0, ge=0, le=64, description="transport delay, control samples")
    noise_rms: float = Field(..., ge=0.0, description="white noise, µN or µm rms")
    bias: float = Field(0.0, description="constant zero error, µN or µm (what a tare removes)")


class SimPhysics(Model):
    """Everything the simulated DAQ needs to be a physically credible rig."""

    substeps: int = Field(4, ge=1, le=100, description="integrator substeps per control sample")
    stage: Stage = Field(default_factory=Stage, description="piezo stage")
    hysteresis: BoucWen = Field(default_factory=BoucWen, description="Bouc–Wen hysteresis")
    amplifier: AmplifierDynamics = Field(default_factory=AmplifierDynamics, description="amplifier dynamics")
    environment: Membrane | Embryo = Field(default_factory=Membrane, discriminator="kind",
                                           description="contact environment")
    load: Load = Field(default_factory=Load, description="extra load on the rod")
    disturbance: Disturbance = Field(default_factory=Disturbance,
                                     description="stage force, piezo gain drift, friction (all off by default)")
    force_sensor: SensorModel = Field(
        default_factory=lambda: SensorModel(bandwidth_hz=5000.0, delay_samples=0, noise_rms=0.5),
        description="AE081 + conditioner: µN rms noise",
    )
    position_sensor: SensorModel = Field(
        default_factory=lambda: SensorModel(bandwidth_hz=10000.0, delay_samples=1, noise_rms=0.02),
        description="LK-H022: µm rms noise",
    )
    quantize: bool = Field(True, description="quantize analog inputs and output to the DAQ resolution")

    @model_validator(mode="after")
    def _load_ok(self) -> "SimPhysics":
        if self.load.end_kg < self.load.start_kg:
            raise ValueError("load.end_kg must be ≥ load.start_kg")
        return self

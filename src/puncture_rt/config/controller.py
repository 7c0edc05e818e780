"""Controller gains and impedance parameters (paper section III, IV-C).

All gains are in the paper's working units: position µm, force µN, voltage V, time s
(docs/reading-decisions.md §1). Every rule the paper states is enforced here.
"""

from __future__ import annotations

import math
from enum import Enum

from pydantic import Field, model_validator

from puncture_rt.config._base import LocatedValueError, Model

#: Loop-rate range the stack supports, Hz: ``gains.dt_s`` (and ``--rate``) must lie in it.
#: Below 100 Hz a piezo stage is not under control (and Ctrl-C waits a whole period);
#: above 100 kHz no host keeps the deadlines (docs/realtime.md).
RATE_MIN_HZ: float = 100.0
RATE_MAX_HZ: float = 100_000.0


def period_problem(dt_s: float) -> str | None:
    """Why ``dt_s`` is not a usable control period (None: it is).

    The period must lie in 1/RATE_MAX_HZ … 1/RATE_MIN_HZ and be a whole number of ns,
    because the clocks count integer ns.
    """
    if not math.isfinite(dt_s) or not 1.0 / RATE_MAX_HZ <= dt_s <= 1.0 / RATE_MIN_HZ:
        return (f"must be between {1.0 / RATE_MAX_HZ:g} s and {1.0 / RATE_MIN_HZ:g} s "
                f"(a {RATE_MIN_HZ:g} Hz … {RATE_MAX_HZ:g} Hz loop)")
    ns = dt_s * 1e9
    if abs(ns - round(ns)) > 1e-3:
        return "must be a whole number of ns"
    return None


def rate_problem(rate_hz: float) -> str | None:
    """Why ``rate_hz`` is not a usable loop rate (None: it is): RATE_MIN_HZ … RATE_MAX_HZ, a period of whole ns."""
    if not (math.isfinite(rate_hz) and RATE_MIN_HZ <= rate_hz <= RATE_MAX_HZ):
        return f"must be between {RATE_MIN_HZ:g} Hz and {RATE_MAX_HZ:g} Hz"
    why = period_problem(round(1e9 / rate_hz) * 1e-9)
    if why is not None or abs(1e9 / rate_hz - round(1e9 / rate_hz)) > 1e-6:
        return "its period must be a whole number of ns"
    return None


class ControllerName(str, Enum):
    """The four controllers of the paper (section IV-C), and one documented variant."""

    TDIC = "tdic"
    ARTDIC = "artdic"
    ARETDIC_I = "aretdic_i"
    ARETDIC = "aretdic"
    #: not the paper's: ARETDIC without the −ż(t−Δt) term of Q (docs/controllers.md, docs/reading-decisions.md §3)
    ARETDIC_NOZDOT = "aretdic_nozdot"


class Adaptation(str, Enum):
    """How k̂ of eq. 27 is kept bounded (docs/session.md has the study, docs/reading-decisions.md §3 the reading)."""

    #: eq. 27 verbatim: k̂ grows for as long as |s| stays above μ
    PAPER = "paper"
    #: eq. 27, then k̂ projected onto [k_m, k_max]
    PROJECTION = "projection"
    #: eq. 27 − λ·(k̂ − k_m), σ-modification (leakage toward k_m)
    LEAKAGE = "leakage"


class FilterKind(str, Enum):
    """Low-pass used on a numerically differentiated signal."""

    NONE = "none"
    LOWPASS1 = "lowpass1"  # first-order, exact (matched) discretization
    LOWPASS2 = "lowpass2"  # two cascaded first-order sections, same cutoff


class DerivativeFilter(Model):
    """Filter on a numerical derivative (docs/reading-decisions.md §4: raw ẍ amplifies noise by √6·σ/Δt²)."""

    kind: FilterKind = Field(FilterKind.LOWPASS2, description="filter type")
    cutoff_hz: float = Field(1000.0, gt=0.0, le=1e9, description="cutoff frequency, Hz")


class Gains(Model):
    """Control parameters (section IV-C). Units: µm, µN, V, s."""

    dt_s: float = Field(1e-4, gt=0.0, description="Δt, sample period and TDE delay, s "
                        "(1e-5 … 1e-2 s, i.e. 100 Hz … 100 kHz, a whole number of ns)")
    M_tilde: float = Field(0.105e-5, gt=0.0, le=1e9, description="M̃, TDE gain, V·s²/µm (> 0)")
    alpha: float = Field(0.3, ge=0.0, le=1e9, description="α, ETDC adjustment (eq. 22), dimensionless (≥ 0)")
    c1: float = Field(1.6, gt=0.0, le=1e9, description="c1, manifold gain (eq. 17), 1/s (> 0)")
    c2: float = Field(1.7, gt=0.0, le=1e9, description="c2, manifold gain (eq. 17) (> 0)")
    rho: float = Field(0.4, gt=0.0, lt=1.0, description="ρ, manifold exponent (eq. 17), 0 < ρ < 1")
    p: float = Field(1.3, gt=1.0, le=5.0, description="p, reaching-law exponent (eq. 18), 1 < p ≤ 5 "
                   "(|s|^p overflows a float past that)")
    k1: float = Field(30.0, gt=0.0, le=1e9, description="k1, reaching law (eq. 18) (> 0)")
    k2: float = Field(2.6, gt=0.0, le=1e9, description="k2, reaching law (eq. 18) (> 0)")
    k3: float = Field(54.0, gt=0.0, le=1e9, description="k3, reaching law (eq. 18) (> 0)")
    gamma: float = Field(0.06, gt=0.0, le=1e9, description="γ, adaptive-gain rate (eq. 27), µm/s³ (> 0)")
    mu: float = Field(0.005, gt=0.0, le=1e9, description="μ, adaptive-gain threshold on |s| (eq. 27) (> 0)")
    k_m: float = Field(3.5, gt=0.0, le=1e9, description="k_m, adaptive-gain floor (eq. 27), µm/s² (> 0)")
    k_hat0: float | None = Field(None, gt=0.0, le=1e9, description="k̂(0), µm/s²; default k_m (docs/reading-decisions.md §3)")
    adaptation: Adaptation = Field(Adaptation.PROJECTION, description="k̂'s law: paper (eq. 27 verbatim), projection "
                                   "(onto [k_m, k_max]) or leakage (σ-modification); docs/session.md")
    k_max: float = Field(1.0e5, gt=0.0, le=1e12, description="k_max, projection's upper bound on k̂, µm/s² "
                         "(M̃·k_max is the switching term's amplitude, V; docs/session.md)")
    leakage_per_s: float = Field(1.0, gt=0.0, le=1e4, description="λ, σ-modification's leakage rate, 1/s")
    accel_filter: DerivativeFilter = Field(
        default_factory=DerivativeFilter, description="filter on ẍ(t−Δt) used by TDE (eq. 16)"
    )
    velocity_filter: DerivativeFilter = Field(
        default_factory=lambda: DerivativeFilter(kind=FilterKind.LOWPASS1, cutoff_hz=2000.0),
        description="filter on ẋ used for ė_p",
    )

    @model_validator(mode="after")
    def _period(self) -> "Gains":
        why = period_problem(self.dt_s)
        if why is not None:
            raise LocatedValueError("dt_s", f"{why} (got {self.dt_s!r})")
        return self

    @model_validator(mode="after")
    def _bounds(self) -> "Gains":
        if self.adaptation is Adaptation.PROJECTION:
            if self.k_max <= self.k_m:
                raise LocatedValueError("k_max", f"must be above k_m = {self.k_m:g} µm/s² (got {self.k_max!r})")
            if self.k_hat_initial > self.k_max:
                raise LocatedValueError("k_hat0", f"must not exceed k_max = {self.k_max:g} µm/s² "
                                        f"(got {self.k_hat_initial!r})")
        return self

    @property
    def k_hat_initial(self) -> float:
        """k̂(0): ``k_hat0`` if set, else the floor ``k_m``."""
        return self.k_m if self.k_hat0 is None else self.k_hat0


class Impedance(Model):
    """Target impedance m_d·ë_p + b_d·ė_p + k_d·e_p = −k_f·e_f (eq. 2), in µm/µN/s units.

    ``k_f = 0`` turns the controller into a position controller (section IV-E).
    """

    m_d: float = Field(0.0015, gt=0.0, le=1e9, description="m_d, desired inertia, µN·s²/µm (> 0)")
    b_d: float = Field(300.0, gt=0.0, le=1e9, description="b_d, desired damping, µN·s/µm (> 0)")
    k_d: float = Field(500.0, gt=0.0, le=1e9, description="k_d, desired stiffness, µN/µm (> 0)")
    k_f: float = Field(10000.0, ge=0.0, le=1e9, description="k_f, force-error weight, dimensionless (≥ 0)")

    @model_validator(mode="after")
    def _note2(self) -> "Impedance":
        b2 = self.b_d * self.b_d  # not b_d**2: float ** raises OverflowError where * gives inf
        if b2 < 4.0 * self.m_d * self.k_d:
            raise ValueError(
                f"b_d² ≥ 4·m_d·k_d is required (Note 2, eq. 13): "
                f"b_d²={b2:g} < 4·m_d·k_d={4 * self.m_d * self.k_d:g}"
            )
        return self

    def roots(self) -> tuple[float, float]:
        """(Υ, Ω) of eq. 14, Υ the small root (docs/reading-decisions.md §2), both 1/s.

        Computed in the cancellation-free form: Υ = K_d / Ω.
        """
        bd = self.b_d / self.m_d
        kd = self.k_d / self.m_d
        disc = math.sqrt(max(bd * bd - 4.0 * kd, 0.0))
        omega = 0.5 * (bd + disc)
        return kd / omega, omega


class ImpedanceOverride(Model):
    """Partial impedance change applied when a phase starts; unset fields keep their value."""

    m_d: float | None = Field(None, gt=0.0, description="m_d, µN·s²/µm")
    b_d: float | None = Field(None, gt=0.0, description="b_d, µN·s/µm")
    k_d: float | None = Field(None, gt=0.0, description="k_d, µN/µm")
    k_f: float | None = Field(None, ge=0.0, description="k_f, dimensionless")

    def apply(self, base: Impedance) -> Impedance:
        """Return ``base`` with the set fields replaced (Note 2 is re-checked)."""
        upd = {k: v for k, v in self.model_dump().items() if v is not None}
        return Impedance.model_validate({**base.model_dump(), **upd})


class Environment(Model):
    """Hunt–Crossley environment parameters for the steady-state calculator (eqs. 4–7).

    f_e = k_e·δⁿ + b_e·δⁿ·ẋ with δ = x − x_e (µm), f in µN.
    """

    k_e: float = Field(..., gt=0.0, le=1e6, description="k_e, HC stiffness, µN/µmⁿ (> 0)")
    b_e: float = Field(0.0, ge=0.0, description="b_e, HC damping, µN·s/µmⁿ⁺¹ (≥ 0)")
    n: float = Field(..., gt=0.0, le=5.0, description="n, HC exponent (0 < n ≤ 5)")
    x_e_um: float = Field(0.0, description="x_e, environment equilibrium (contact) position, µm")

"""The tuned parameters, which controller uses which, and the paper's constraints on them.

Every parameter is a dotted run-file key (``gains.M_tilde``, ``impedance.b_d``) so a
candidate is a plain ``{key: value}`` patch. The constraints are the paper's: all gains
positive, 0 < ρ < 1, p > 1 (eq. 17–18), and Note 2's b_d² ≥ 4·m_d·k_d (eq. 13).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum

from puncture_rt.config import laws

#: Stands for "0" where the schema wants a positive number (k1..k3, γ at the start of Note 4).
ZERO: float = 1e-9

Patch = dict[str, float]


class Domain(str, Enum):
    """Where a parameter may lie."""

    POSITIVE = "positive"   # > 0
    UNIT = "unit"           # 0 < v < 1 (ρ)
    ABOVE_ONE = "above_one"  # > 1 (p)
    NONNEG = "nonneg"       # ≥ 0 (α)


@dataclass(frozen=True, slots=True)
class Param:
    """One tuned parameter."""

    key: str
    symbol: str
    domain: Domain = Domain.POSITIVE

    def to_unbounded(self, v: float) -> float:
        """The value on the real line the optimizer searches (log, logit, log(p − 1))."""
        if self.domain is Domain.UNIT:
            return math.log(v / (1.0 - v))
        if self.domain is Domain.ABOVE_ONE:
            return math.log(v - 1.0)
        if self.domain is Domain.NONNEG:
            return math.log(v + 1e-3)
        return math.log(v)

    def from_unbounded(self, y: float) -> float:
        """Inverse of :meth:`to_unbounded`; always inside the domain."""
        y = max(min(y, 700.0), -700.0)
        if self.domain is Domain.UNIT:
            return min(max(1.0 / (1.0 + math.exp(-y)), 1e-6), 1.0 - 1e-6)
        if self.domain is Domain.ABOVE_ONE:
            return 1.0 + max(math.exp(y), 1e-6)
        if self.domain is Domain.NONNEG:
            return max(math.exp(y) - 1e-3, 0.0)
        return max(math.exp(y), ZERO)


M_TILDE = Param("gains.M_tilde", "M̃")
C1, C2 = Param("gains.c1", "c1"), Param("gains.c2", "c2")
RHO = Param("gains.rho", "ρ", Domain.UNIT)
P = Param("gains.p", "p", Domain.ABOVE_ONE)
K1, K2, K3 = Param("gains.k1", "k1"), Param("gains.k2", "k2"), Param("gains.k3", "k3")
K_M, GAMMA, MU = Param("gains.k_m", "k_m"), Param("gains.gamma", "γ"), Param("gains.mu", "μ")
ALPHA = Param("gains.alpha", "α", Domain.NONNEG)
K_D, B_D, M_D = Param("impedance.k_d", "k_d"), Param("impedance.b_d", "b_d"), Param("impedance.m_d", "m_d")

#: the Param of every key the paper's tuning knows (its symbol and domain); any other key a law
#: names is searched as a positive number, its symbol the key's last part
KNOWN: dict[str, Param] = {p.key: p for p in (M_TILDE, C1, C2, RHO, P, K1, K2, K3, K_M, GAMMA, MU, ALPHA, K_D, B_D, M_D)}


def _param(key: str) -> Param:
    return KNOWN.get(key) or Param(key, key.rsplit(".", 1)[-1])


def params_for(controller: str) -> tuple[Param, ...]:
    """The parameters ``controller`` uses, in its law's order (``Law.tuning``; stage 2 adds p where used).

    TDIC has no ITSM manifold or reaching law (eq. 29), ARTDIC no α (eq. 30).
    """
    return tuple(_param(k) for k in laws.get(controller).tuning)


def uses_p(controller: str) -> bool:
    """Whether the reaching-law exponent p is part of the controller (the z-based laws: they use c1, the ITSM)."""
    return C1.key in laws.get(controller).tuning


def note4_applies(controller: str) -> bool:
    """Whether Note 4's staircase tunes ``controller`` (a law with the paper's M̃: the skeleton's laws)."""
    return M_TILDE.key in laws.get(controller).tuning


def note2_ok(patch: Mapping[str, float], base: Mapping[str, float]) -> bool:
    """Note 2 (eq. 13): b_d² ≥ 4·m_d·k_d, with unset values taken from ``base`` (True if unknown)."""
    if any(k not in patch and k not in base for k in (B_D.key, M_D.key, K_D.key)):
        return True

    def get(k: str) -> float:
        return float(patch.get(k, base[k]))

    return get(B_D.key) ** 2 >= 4.0 * get(M_D.key) * get(K_D.key)


def note2_project(patch: Patch, base: Mapping[str, float]) -> Patch:
    """``patch`` with b_d raised to the Note 2 bound where it fell below it."""
    if note2_ok(patch, base):
        return patch
    m_d = float(patch.get(M_D.key, base[M_D.key]))
    k_d = float(patch.get(K_D.key, base[K_D.key]))
    return {**patch, B_D.key: 2.0 * math.sqrt(m_d * k_d) * (1.0 + 1e-9)}

"""The adaptive switching gain k̂ (eq. 27), as printed or bounded.

The equation is the kernel :func:`gain_update`; :class:`AdaptiveGain` is a thin wrapper
over its slot of the state and params containers. The law in use is a code in the params
(``ADAPT_*``, from ``gains.adaptation``): the paper's eq. 27 verbatim, or eq. 27 with a
projection onto [k_m, k_max], or eq. 27 with σ-modification (leakage toward k_m).
docs/session.md has the study behind the choice and docs/reading-decisions.md §3 the reading.
"""

from __future__ import annotations

from puncture_rt.blocks.controllers._view import PieceView, param_field, state_field
from puncture_rt.core.compile.jit import FloatBuf, njit

# state slot
_K_HAT = 0
GAIN_STATE = 1
# params slot
_GAMMA_DT = 0
_MU = 1
_INV_MU = 2
_K_M = 3
_MODE = 4      # ADAPT_*
_K_MAX = 5     # projection's upper bound, µm/s²
_LEAK_DT = 6   # σ-modification's λ·Δt
GAIN_PARAMS = 7

#: eq. 27 as printed (k̂ unbounded whenever |s| stays above μ)
ADAPT_PAPER = 0
#: eq. 27, then k̂ projected onto [k_m, k_max]
ADAPT_PROJECTION = 1
#: eq. 27 − λ·(k̂ − k_m) (σ-modification), floor k_m
ADAPT_LEAKAGE = 2
#: the code of each ``gains.adaptation`` value
ADAPT_CODES: dict[str, int] = {"paper": ADAPT_PAPER, "projection": ADAPT_PROJECTION, "leakage": ADAPT_LEAKAGE}


@njit
def gain_update(st: FloatBuf, o: int, pr: FloatBuf, p: int, s: float) -> float:
    """Push s; return the new k̂ (eq. 27, forward Euler, floor k_m; bounded by the mode)."""
    a = abs(s)
    k = st[o + _K_HAT]
    mu = pr[p + _MU]
    if a > mu:
        k += pr[p + _GAMMA_DT] * a * pr[p + _INV_MU]
    elif k > pr[p + _K_M]:
        k -= pr[p + _GAMMA_DT] * a * pr[p + _INV_MU]  # sign(|s| − μ) = −1 (0 at |s| = μ)
        if a == mu:
            k = st[o + _K_HAT]
        if k < pr[p + _K_M]:
            k = pr[p + _K_M]
    mode = pr[p + _MODE]
    if mode == ADAPT_PROJECTION:
        if k > pr[p + _K_MAX]:
            k = pr[p + _K_MAX]
    elif mode == ADAPT_LEAKAGE:
        k -= pr[p + _LEAK_DT] * (k - pr[p + _K_M])  # σ-modification: dk̂/dt −= λ·(k̂ − k_m)
        if k < pr[p + _K_M]:
            k = pr[p + _K_M]
    st[o + _K_HAT] = k
    return k


class AdaptiveGain(PieceView):
    """dk̂/dt = γ·(|s|/μ)·sign(|s| − μ) if k̂ > k_m or |s| > μ, else 0  (eq. 27).

    The paper typesets k̂ for its rate (docs/reading-decisions.md §3). The gain freezes when
    k̂ ≤ k_m and |s| ≤ μ, so k_m is a floor: a decreasing step never goes below it.
    Integrated with forward Euler. As printed the rate is not bounded: while |s| stays
    above μ, k̂ only grows (docs/session.md). ``mode`` bounds it:

    - ``ADAPT_PAPER``: eq. 27 verbatim;
    - ``ADAPT_PROJECTION``: eq. 27, then k̂ ← min(k̂, k_max) (projection onto [k_m, k_max]);
    - ``ADAPT_LEAKAGE``: dk̂/dt = eq. 27 − λ·(k̂ − k_m) (σ-modification), floor k_m.

    Parameters
    ----------
    gamma, mu, k_m
        γ (µm/s³), μ (units of s), k_m (µm/s²) of eq. 27.
    k0
        k̂(0), µm/s²; the paper gives none, k_m is used by default.
    dt_s
        Δt, s.
    mode
        ``ADAPT_*``.
    k_max
        Projection's bound, µm/s² (``ADAPT_PROJECTION``).
    leak_per_s
        λ, 1/s (``ADAPT_LEAKAGE``).
    at
        The slot inside a controller's containers; ``None``: containers of its own.
    """

    __slots__ = ()
    STATE_SIZE = GAIN_STATE
    PARAMS_SIZE = GAIN_PARAMS

    gamma_dt = param_field(_GAMMA_DT, "γ·Δt.")
    mu = param_field(_MU, "μ.")
    k_m = param_field(_K_M, "k_m, the floor of k̂.")
    k_max = param_field(_K_MAX, "k_max, the projection's bound, µm/s².")
    k_hat = state_field(_K_HAT, "k̂ (eq. 27), µm/s².")

    # (10 parameters: the adaptation law's gains and bounds, one keyword each as the run file names them)
    def __init__(self, *, gamma: float, mu: float, k_m: float, k0: float, dt_s: float,  # noqa: PLR0913
                 mode: int = ADAPT_PAPER, k_max: float = float("inf"), leak_per_s: float = 0.0,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        # nine keywords: the three laws' parameters side by side, as the config names them
        super().__init__(at)
        pr, p = self._pr, self._p
        pr[p + _GAMMA_DT] = gamma * dt_s
        pr[p + _MU] = mu
        pr[p + _INV_MU] = 1.0 / mu
        pr[p + _K_M] = k_m
        pr[p + _MODE] = float(mode)
        pr[p + _K_MAX] = k_max
        pr[p + _LEAK_DT] = leak_per_s * dt_s
        self._st[self._o + _K_HAT] = k0

    def update(self, s: float) -> float:
        """Push s; return the new k̂."""
        return float(gain_update(self._st, self._o, self._pr, self._p, s))

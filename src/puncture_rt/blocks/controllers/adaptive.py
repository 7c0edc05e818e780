"""The adaptive switching gain k̂ (eq. 27).

The equation is the kernel :func:`gain_update`; :class:`AdaptiveGain` is a thin wrapper
over its slot of the state and params containers.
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
GAIN_PARAMS = 4


@njit
def gain_update(st: FloatBuf, o: int, pr: FloatBuf, p: int, s: float) -> float:
    """Push s; return the new k̂ (eq. 27, forward Euler, floor k_m)."""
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
    st[o + _K_HAT] = k
    return k


class AdaptiveGain(PieceView):
    """dk̂/dt = γ·(|s|/μ)·sign(|s| − μ) if k̂ > k_m or |s| > μ, else 0  (eq. 27).

    The paper typesets k̂ for its rate (docs/reading-decisions.md §3). The gain freezes when
    k̂ ≤ k_m and |s| ≤ μ, so k_m is a floor: a decreasing step never goes below it.
    Integrated with forward Euler (the rate is bounded and slow).

    Parameters
    ----------
    gamma, mu, k_m
        γ, μ, k_m of eq. 27.
    k0
        k̂(0); the paper gives none, k_m is used by default.
    at
        The slot inside a controller's containers; ``None``: containers of its own.
    """

    __slots__ = ()
    STATE_SIZE = GAIN_STATE
    PARAMS_SIZE = GAIN_PARAMS

    gamma_dt = param_field(_GAMMA_DT, "γ·Δt.")
    mu = param_field(_MU, "μ.")
    k_m = param_field(_K_M, "k_m, the floor of k̂.")
    k_hat = state_field(_K_HAT, "k̂ (eq. 27), µm/s².")

    def __init__(self, *, gamma: float, mu: float, k_m: float, k0: float, dt_s: float,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        super().__init__(at)
        pr, p = self._pr, self._p
        pr[p + _GAMMA_DT] = gamma * dt_s
        pr[p + _MU] = mu
        pr[p + _INV_MU] = 1.0 / mu
        pr[p + _K_M] = k_m
        self._st[self._o + _K_HAT] = k0

    def update(self, s: float) -> float:
        """Push s; return the new k̂."""
        return float(gain_update(self._st, self._o, self._pr, self._p, s))

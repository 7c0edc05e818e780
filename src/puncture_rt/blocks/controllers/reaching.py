"""The fixed-time super-twisting reaching law (eq. 18).

The equation is the kernel :func:`reach_update`; :class:`SuperTwistingReachingLaw` is a
thin wrapper over its slot of the state and params containers.
"""

from __future__ import annotations

from puncture_rt.blocks.controllers._view import PieceView, param_field, state_field
from puncture_rt.blocks.controllers.manifolds import sig, sign
from puncture_rt.core.compile.jit import FloatBuf, njit

# state slot
_SIGN_INTEGRAL = 0
REACH_STATE = 1
# params slot
_K1 = 0
_K2 = 1
_HALF_K3 = 2
_P = 3
_DT = 4
REACH_PARAMS = 5


@njit
def reach_update(st: FloatBuf, o: int, pr: FloatBuf, p: int, s: float) -> float:
    """Push s; return −k1·sig(s)^½ − k2·sig(s)^p − (k3/2)·∫sign(s) dt (eq. 18 without φ)."""
    w = st[o + _SIGN_INTEGRAL] + sign(s) * pr[p + _DT]
    st[o + _SIGN_INTEGRAL] = w
    return -pr[p + _K1] * sig(s, 0.5) - pr[p + _K2] * sig(s, pr[p + _P]) - pr[p + _HALF_K3] * w


class SuperTwistingReachingLaw(PieceView):
    """ṡ = −k1·sig(s)^½ − k2·sig(s)^p + ω,  ω̇ = −(k3/2)·sign(s)  (eq. 18).

    :meth:`update` returns the right-hand side without the Lipschitz disturbance φ
    (φ is the plant's, not a controller term: docs/reading-decisions.md §3):
    −k1·|s|^½·sign(s) − k2·|s|^p·sign(s) − (k3/2)·∫sign(s) dt.
    The integral uses the rectangle rule including the current sample.
    """

    __slots__ = ()
    STATE_SIZE = REACH_STATE
    PARAMS_SIZE = REACH_PARAMS

    k1 = param_field(_K1, "k1.")
    k2 = param_field(_K2, "k2.")
    half_k3 = param_field(_HALF_K3, "k3/2.")
    p = param_field(_P, "p, the reaching-law exponent.")
    sign_integral = state_field(_SIGN_INTEGRAL, "∫sign(s) dt, s.")

    def __init__(self, *, k1: float, k2: float, k3: float, p: float, dt_s: float,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        super().__init__(at)
        pr, q = self._pr, self._p
        pr[q + _K1] = k1
        pr[q + _K2] = k2
        pr[q + _HALF_K3] = 0.5 * k3
        pr[q + _P] = p
        pr[q + _DT] = dt_s

    def update(self, s: float) -> float:
        """Push s; return the reaching-law value (units of ṡ)."""
        return float(reach_update(self._st, self._o, self._pr, self._p, s))

"""The fixed-time super-twisting reaching law (eq. 18)."""

from __future__ import annotations

from puncture_rt.controllers.manifolds import sig, sign


class SuperTwistingReachingLaw:
    """ṡ = −k1·sig(s)^½ − k2·sig(s)^p + ω,  ω̇ = −(k3/2)·sign(s)  (eq. 18).

    :meth:`update` returns the right-hand side without the Lipschitz disturbance φ
    (φ is the plant's, not a controller term: docs/reading-decisions.md §3):
    −k1·|s|^½·sign(s) − k2·|s|^p·sign(s) − (k3/2)·∫sign(s) dt.
    The integral uses the rectangle rule including the current sample.
    """

    __slots__ = ("k1", "k2", "half_k3", "p", "_dt", "sign_integral")

    def __init__(self, *, k1: float, k2: float, k3: float, p: float, dt_s: float) -> None:
        self.k1 = k1
        self.k2 = k2
        self.half_k3 = 0.5 * k3
        self.p = p
        self._dt = dt_s
        self.sign_integral = 0.0

    def update(self, s: float) -> float:
        """Push s; return the reaching-law value (units of ṡ)."""
        self.sign_integral += sign(s) * self._dt
        return -self.k1 * sig(s, 0.5) - self.k2 * sig(s, self.p) - self.half_k3 * self.sign_integral

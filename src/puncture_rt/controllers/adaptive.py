"""The adaptive switching gain k̂ (eq. 27)."""

from __future__ import annotations


class AdaptiveGain:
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
    """

    __slots__ = ("gamma_dt", "mu", "_inv_mu", "k_m", "k_hat")

    def __init__(self, *, gamma: float, mu: float, k_m: float, k0: float, dt_s: float) -> None:
        self.gamma_dt = gamma * dt_s
        self.mu = mu
        self._inv_mu = 1.0 / mu
        self.k_m = k_m
        self.k_hat = k0

    def update(self, s: float) -> float:
        """Push s; return the new k̂."""
        a = abs(s)
        k = self.k_hat
        if a > self.mu:
            k += self.gamma_dt * a * self._inv_mu
        elif k > self.k_m:
            k -= self.gamma_dt * a * self._inv_mu  # sign(|s| − μ) = −1 (0 at |s| = μ)
            if a == self.mu:
                k = self.k_hat
            if k < self.k_m:
                k = self.k_m
        self.k_hat = k
        return k

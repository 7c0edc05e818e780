"""Exactly discretized low-pass filters and the numerical differentiator used by TDE.

All filters use the matched (zero-order-hold exact) discretization
y_k = a·y_(k−1) + (1 − a)·x_k with a = exp(−2π·f_c·Δt), which stays stable for any
f_c·Δt, unlike forward Euler (docs/reading-decisions.md §2).
"""

from __future__ import annotations

import math

from puncture_rt.config.controller import DerivativeFilter, FilterKind


class LowPass:
    """Zero, one or two cascaded exact first-order low-pass sections.

    Parameters
    ----------
    spec
        Filter kind and cutoff (Hz).
    dt_s
        Sample period Δt, s.
    """

    __slots__ = ("_a", "_b", "_sections", "_y1", "_y2", "_primed")

    def __init__(self, spec: DerivativeFilter, dt_s: float) -> None:
        self._sections = {FilterKind.NONE: 0, FilterKind.LOWPASS1: 1, FilterKind.LOWPASS2: 2}[spec.kind]
        self._a = math.exp(-2.0 * math.pi * spec.cutoff_hz * dt_s)
        self._b = 1.0 - self._a
        self._y1 = 0.0
        self._y2 = 0.0
        self._primed = False

    def reset(self, value: float) -> None:
        """Set the filter state as if ``value`` had been applied forever."""
        self._y1 = self._y2 = value
        self._primed = True

    def __call__(self, x: float) -> float:
        """Filter one sample."""
        n = self._sections
        if n == 0:
            return x
        if not self._primed:
            self.reset(x)
            return x
        y1 = self._a * self._y1 + self._b * x
        self._y1 = y1
        if n == 1:
            return y1
        y2 = self._a * self._y2 + self._b * y1
        self._y2 = y2
        return y2


class Differentiator:
    """Velocity ẋ(t) and acceleration ẍ(t−Δt) from sampled position (eq. 16).

    ẋ_k = (x_k − x_(k−1))/Δt and ẍ_(k−1) = (x_k − 2·x_(k−1) + x_(k−2))/Δt², the central
    difference, which is exactly the ẍ(t−Δt) TDE needs. Each passes through its own
    configurable low-pass (docs/reading-decisions.md §4). The first samples repeat x_0, so the
    derivatives start at zero instead of a spike.
    """

    __slots__ = ("_dt", "_inv_dt", "_inv_dt2", "_x1", "_x2", "_started", "_vf", "_af")

    def __init__(self, dt_s: float, *, velocity: DerivativeFilter, accel: DerivativeFilter) -> None:
        self._dt = dt_s
        self._inv_dt = 1.0 / dt_s
        self._inv_dt2 = 1.0 / (dt_s * dt_s)
        self._x1 = 0.0
        self._x2 = 0.0
        self._started = False
        self._vf = LowPass(velocity, dt_s)
        self._af = LowPass(accel, dt_s)

    def update(self, x: float) -> tuple[float, float]:
        """Push x_k; return (ẋ_k, ẍ_(k−1)), µm/s and µm/s², both filtered."""
        if not self._started:
            self._x1 = self._x2 = x
            self._started = True
            self._vf.reset(0.0)
            self._af.reset(0.0)
        v = (x - self._x1) * self._inv_dt
        a = (x - 2.0 * self._x1 + self._x2) * self._inv_dt2
        self._x2 = self._x1
        self._x1 = x
        return self._vf(v), self._af(a)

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

    __slots__ = ("_dt", "_inv_dt", "_inv_dt2", "_x1", "_x2", "_started", "_vf", "_af", "_hold", "_v", "_a")

    #: samples after a (re)start before ẍ(t−Δt) is again a difference of samples Δt apart
    settle_samples = 2
    #: samples a gap takes to reach the measurement (a sensor's transport delay, e.g. the
    #: LK-H022's processing: one sample); a restart after a gap waits this long
    gap_lag_samples = 1

    def __init__(self, dt_s: float, *, velocity: DerivativeFilter, accel: DerivativeFilter) -> None:
        self._dt = dt_s
        self._inv_dt = 1.0 / dt_s
        self._inv_dt2 = 1.0 / (dt_s * dt_s)
        self._x1 = 0.0
        self._x2 = 0.0
        self._started = False
        self._vf = LowPass(velocity, dt_s)
        self._af = LowPass(accel, dt_s)
        self._hold = 0   # samples whose differences span a gap: outputs held
        self._v = 0.0
        self._a = 0.0

    @property
    def gap_samples(self) -> int:
        """Samples after a gap whose ẍ(t−Δt) would span it: ``gap_lag_samples + settle_samples``."""
        return self.gap_lag_samples + self.settle_samples

    def reprime(self) -> None:
        """A gap in the samples: restart the differences after it (gap policy).

        The next ``gap_lag_samples`` samples may still be measured before the gap (a
        sensor's transport delay); the sample after them becomes x_(k−1) = x_(k−2). Until
        then the filtered velocity is held, and ẍ until two differences Δt apart exist
        (:attr:`gap_samples` samples in all). The filters keep their state.
        """
        self._hold = self.gap_samples

    def update(self, x: float) -> tuple[float, float]:
        """Push x_k; return (ẋ_k, ẍ_(k−1)), µm/s and µm/s², both filtered."""
        hold = self._hold
        if hold:
            self._hold = hold - 1
            if hold == self.settle_samples:  # the first sample measured after the gap: restart here
                self._x1 = self._x2 = x
                return self._v, self._a
        if not self._started:
            self._x1 = self._x2 = x
            self._started = True
            self._vf.reset(0.0)
            self._af.reset(0.0)
        v = (x - self._x1) * self._inv_dt
        a = (x - 2.0 * self._x1 + self._x2) * self._inv_dt2
        self._x2 = self._x1
        self._x1 = x
        if hold > self.settle_samples:   # still measured across the gap: nothing valid
            return self._v, self._a
        self._v = self._vf(v)
        if hold:                          # the velocity is valid again, ẍ not yet
            return self._v, self._a
        self._a = self._af(a)
        return self._v, self._a

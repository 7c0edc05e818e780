"""Exactly discretized low-pass filters and the numerical differentiator used by TDE.

All filters use the matched (zero-order-hold exact) discretization
y_k = a·y_(k−1) + (1 − a)·x_k with a = exp(−2π·f_c·Δt), which stays stable for any
f_c·Δt, unlike forward Euler (docs/reading-decisions.md §2).

The equations are the kernels :func:`lowpass_step` and :func:`diff_update` (compiled by
:func:`puncture_rt.core.compile.jit.njit`); :class:`LowPass` and :class:`Differentiator` are thin
wrappers over their slots of the state and params containers.
"""

from __future__ import annotations

import math

from puncture_rt.config.controller import DerivativeFilter, FilterKind
from puncture_rt.blocks.controllers._view import PieceView, param_field, state_field
from puncture_rt.core.compile.jit import FloatBuf, njit

# LowPass state slot
_Y1 = 0
_Y2 = 1
_PRIMED = 2
LP_STATE = 3
# LowPass params slot
_SECTIONS = 0
_A = 1
_B = 2
LP_PARAMS = 3


@njit
def lowpass_reset(st: FloatBuf, o: int, value: float) -> None:
    """Set the filter state at ``st[o:]`` as if ``value`` had been applied forever."""
    st[o + _Y1] = value
    st[o + _Y2] = value
    st[o + _PRIMED] = 1.0


@njit
def lowpass_step(st: FloatBuf, o: int, pr: FloatBuf, p: int, x: float) -> float:
    """Filter one sample: y1 = a·y1 + (1 − a)·x, then the same again for two sections."""
    n = pr[p + _SECTIONS]
    if n == 0.0:
        return x
    if st[o + _PRIMED] == 0.0:
        lowpass_reset(st, o, x)
        return x
    a = pr[p + _A]
    b = pr[p + _B]
    y1 = a * st[o + _Y1] + b * x
    st[o + _Y1] = y1
    if n == 1.0:
        return y1
    y2 = a * st[o + _Y2] + b * y1
    st[o + _Y2] = y2
    return y2


def lowpass_init(pr: FloatBuf, p: int, spec: DerivativeFilter, dt_s: float) -> None:
    """Write a filter's params (sections, a, 1 − a) into ``pr[p:]``."""
    pr[p + _SECTIONS] = float({FilterKind.NONE: 0, FilterKind.LOWPASS1: 1, FilterKind.LOWPASS2: 2}[spec.kind])
    a = math.exp(-2.0 * math.pi * spec.cutoff_hz * dt_s)
    pr[p + _A] = a
    pr[p + _B] = 1.0 - a


class LowPass(PieceView):
    """Zero, one or two cascaded exact first-order low-pass sections.

    Parameters
    ----------
    spec
        Filter kind and cutoff (Hz).
    dt_s
        Sample period Δt, s.
    at
        (state, offset, params, offset) of the slot inside a larger container; ``None``:
        the filter owns containers of its own.
    """

    __slots__ = ()
    STATE_SIZE = LP_STATE
    PARAMS_SIZE = LP_PARAMS

    y1 = state_field(_Y1, "First section's output.")
    y2 = state_field(_Y2, "Second section's output.")

    def __init__(self, spec: DerivativeFilter, dt_s: float,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        super().__init__(at)
        lowpass_init(self._pr, self._p, spec, dt_s)

    def reset(self, value: float) -> None:
        """Set the filter state as if ``value`` had been applied forever."""
        lowpass_reset(self._st, self._o, value)

    def __call__(self, x: float) -> float:
        """Filter one sample."""
        return float(lowpass_step(self._st, self._o, self._pr, self._p, x))


# Differentiator state slot
_X1 = 0
_X2 = 1
_STARTED = 2
_HOLD = 3
_V = 4
_ACC = 5
_VF = 6                     # velocity filter's state
_AF = _VF + LP_STATE        # acceleration filter's state
DIFF_STATE = _AF + LP_STATE
# Differentiator params slot
_INV_DT = 0
_INV_DT2 = 1
_VFP = 2
_AFP = _VFP + LP_PARAMS
DIFF_PARAMS = _AFP + LP_PARAMS

#: samples after a (re)start before ẍ(t−Δt) is again a difference of samples Δt apart
SETTLE_SAMPLES = 2
#: samples a gap takes to reach the measurement (a sensor's transport delay)
GAP_LAG_SAMPLES = 1


@njit
def diff_update(st: FloatBuf, o: int, pr: FloatBuf, p: int, x: float) -> tuple[float, float]:
    """Push x_k; return (ẋ_k, ẍ_(k−1)), µm/s and µm/s², both filtered (eq. 16)."""
    hold = st[o + _HOLD]
    if hold != 0.0:
        st[o + _HOLD] = hold - 1.0
        if hold == SETTLE_SAMPLES:  # the first sample measured after the gap: restart here
            st[o + _X1] = x
            st[o + _X2] = x
            return st[o + _V], st[o + _ACC]
    if st[o + _STARTED] == 0.0:
        st[o + _X1] = x
        st[o + _X2] = x
        st[o + _STARTED] = 1.0
        lowpass_reset(st, o + _VF, 0.0)
        lowpass_reset(st, o + _AF, 0.0)
    x1 = st[o + _X1]
    v = (x - x1) * pr[p + _INV_DT]
    a = (x - 2.0 * x1 + st[o + _X2]) * pr[p + _INV_DT2]
    st[o + _X2] = x1
    st[o + _X1] = x
    if hold > SETTLE_SAMPLES:   # still measured across the gap: nothing valid
        return st[o + _V], st[o + _ACC]
    v = lowpass_step(st, o + _VF, pr, p + _VFP, v)
    st[o + _V] = v
    if hold != 0.0:             # the velocity is valid again, ẍ not yet
        return v, st[o + _ACC]
    a = lowpass_step(st, o + _AF, pr, p + _AFP, a)
    st[o + _ACC] = a
    return v, a


class Differentiator(PieceView):
    """Velocity ẋ(t) and acceleration ẍ(t−Δt) from sampled position (eq. 16).

    ẋ_k = (x_k − x_(k−1))/Δt and ẍ_(k−1) = (x_k − 2·x_(k−1) + x_(k−2))/Δt², the central
    difference, which is exactly the ẍ(t−Δt) TDE needs. Each passes through its own
    configurable low-pass (docs/reading-decisions.md §4). The first samples repeat x_0, so the
    derivatives start at zero instead of a spike. The equation is :func:`diff_update`.
    """

    __slots__ = ("_vf", "_af")
    STATE_SIZE = DIFF_STATE
    PARAMS_SIZE = DIFF_PARAMS

    #: samples after a (re)start before ẍ(t−Δt) is again a difference of samples Δt apart
    settle_samples = SETTLE_SAMPLES
    #: samples a gap takes to reach the measurement (a sensor's transport delay, e.g. the
    #: LK-H022's processing: one sample); a restart after a gap waits this long
    gap_lag_samples = GAP_LAG_SAMPLES

    inv_dt = param_field(_INV_DT, "1/Δt, 1/s.")

    def __init__(self, dt_s: float, *, velocity: DerivativeFilter, accel: DerivativeFilter,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        super().__init__(at)
        st, o, pr, p = self._st, self._o, self._pr, self._p
        pr[p + _INV_DT] = 1.0 / dt_s
        pr[p + _INV_DT2] = 1.0 / (dt_s * dt_s)
        self._vf = LowPass(velocity, dt_s, (st, o + _VF, pr, p + _VFP))
        self._af = LowPass(accel, dt_s, (st, o + _AF, pr, p + _AFP))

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
        self._st[self._o + _HOLD] = float(self.gap_samples)

    def update(self, x: float) -> tuple[float, float]:
        """Push x_k; return (ẋ_k, ẍ_(k−1)), µm/s and µm/s², both filtered."""
        v, a = diff_update(self._st, self._o, self._pr, self._p, x)
        return float(v), float(a)

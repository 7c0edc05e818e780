"""Time-delay estimation, plain (eq. 16) and enhanced (eqs. 22–24)."""

from __future__ import annotations

from puncture_rt.config.controller import DerivativeFilter
from puncture_rt.controllers.filters import LowPass


class TimeDelayEstimator:
    """Ĥ = ẍ(t−Δt) − u(t−Δt)/M̃ (eq. 16) and Ξ(t−Δt) = Ĥ − Ĥ(t−Δt) (eq. 23).

    The compensation the control law subtracts (times M̃) is Ĥ + α·Ξ(t−Δt) (eq. 24);
    α = 0 gives plain TDC (TDIC, ARTDIC). u(t−Δt) is the voltage that actually reached
    the plant (after limits), fed back through :meth:`applied`.

    When ẍ is low-pass filtered, u(t−Δt) passes through the same filter, so that both
    terms of Ĥ carry the same delay (the usual filtered-TDE form); with the ``none``
    filter this is exactly eq. 16.

    Parameters
    ----------
    M_tilde
        M̃, V·s²/µm.
    alpha
        α ≥ 0 (eq. 22).
    accel_filter, dt_s
        The filter applied to ẍ, mirrored on u.
    """

    __slots__ = ("M_tilde", "alpha", "_inv_M", "_uf", "_u_prev", "H_hat", "H_hat_prev", "Xi", "_started", "_hold")

    def __init__(self, M_tilde: float, alpha: float, *, accel_filter: DerivativeFilter, dt_s: float) -> None:
        self.M_tilde = M_tilde
        self.alpha = alpha
        self._inv_M = 1.0 / M_tilde
        self._uf = LowPass(accel_filter, dt_s)
        self._u_prev = 0.0
        self.H_hat = 0.0
        self.H_hat_prev = 0.0
        self.Xi = 0.0
        self._started = False
        self._hold = 0

    def hold(self, n: int) -> None:
        """Hold Ĥ for the next ``n`` updates (Ξ = 0): their ẍ spans a gap (gap policy).

        The u(t−Δt) filter keeps tracking the applied voltage meanwhile.
        """
        self._hold = max(self._hold, n)

    def applied(self, u_V: float) -> None:
        """Record the voltage that reached the plant this step (used next step as u(t−Δt))."""
        self._u_prev = u_V

    def update(self, xdd_prev: float) -> float:
        """Push ẍ(t−Δt) (µm/s², already filtered); return Ĥ + α·Ξ(t−Δt), µm/s²."""
        if not self._started:
            self._uf.reset(self._u_prev)
            self._started = True
        h = xdd_prev - self._uf(self._u_prev) * self._inv_M
        if self._hold:
            self._hold -= 1
            h = self.H_hat
        self.H_hat_prev = self.H_hat
        self.H_hat = h
        xi = h - self.H_hat_prev
        self.Xi = xi
        return h + self.alpha * xi

"""Time-delay estimation, plain (eq. 16) and enhanced (eqs. 22–24).

The equation is the kernel :func:`tde_update`; :class:`TimeDelayEstimator` is a thin
wrapper over its slot of the state and params containers.
"""

from __future__ import annotations

from puncture_rt.config.controller import DerivativeFilter
from puncture_rt.blocks.controllers._view import PieceView, param_field, state_field
from puncture_rt.blocks.controllers.filters import LP_PARAMS, LP_STATE, LowPass, lowpass_reset, lowpass_step
from puncture_rt.core.compile.jit import FloatBuf, njit

# state slot
_U_PREV = 0
_H_HAT = 1
_H_HAT_PREV = 2
_XI = 3
_STARTED = 4
_HOLD = 5
_UF = 6                       # the u(t−Δt) filter's state
TDE_STATE = _UF + LP_STATE
# params slot
_M_TILDE = 0
_ALPHA = 1
_INV_M = 2
_UFP = 3
TDE_PARAMS = _UFP + LP_PARAMS
#: public indices into the state slot, for the law kernels
TDE_U_PREV = _U_PREV
TDE_H_HAT = _H_HAT
TDE_XI = _XI


@njit
def tde_applied(st: FloatBuf, o: int, u_V: float) -> None:
    """Record the voltage that reached the plant this step (used next step as u(t−Δt))."""
    st[o + _U_PREV] = u_V


@njit
def tde_update(st: FloatBuf, o: int, pr: FloatBuf, p: int, xdd_prev: float) -> float:
    """Push ẍ(t−Δt) (µm/s², filtered); return Ĥ + α·Ξ(t−Δt), µm/s² (eqs. 16, 23, 24)."""
    u_prev = st[o + _U_PREV]
    if st[o + _STARTED] == 0.0:
        lowpass_reset(st, o + _UF, u_prev)
        st[o + _STARTED] = 1.0
    h = xdd_prev - lowpass_step(st, o + _UF, pr, p + _UFP, u_prev) * pr[p + _INV_M]
    hold = st[o + _HOLD]
    if hold != 0.0:
        st[o + _HOLD] = hold - 1.0
        h = st[o + _H_HAT]
    h_prev = st[o + _H_HAT]
    st[o + _H_HAT_PREV] = h_prev
    st[o + _H_HAT] = h
    xi = h - h_prev
    st[o + _XI] = xi
    return h + pr[p + _ALPHA] * xi


class TimeDelayEstimator(PieceView):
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
    at
        The slot inside a controller's containers; ``None``: containers of its own.
    """

    __slots__ = ("_uf",)
    STATE_SIZE = TDE_STATE
    PARAMS_SIZE = TDE_PARAMS

    M_tilde = param_field(_M_TILDE, "M̃, V·s²/µm.")
    alpha = param_field(_ALPHA, "α (eq. 22).")
    H_hat = state_field(_H_HAT, "Ĥ (eq. 16), µm/s².")
    H_hat_prev = state_field(_H_HAT_PREV, "Ĥ(t−Δt), µm/s².")
    Xi = state_field(_XI, "Ξ(t−Δt) = Ĥ − Ĥ(t−Δt) (eq. 23), µm/s².")

    def __init__(self, M_tilde: float, alpha: float, *, accel_filter: DerivativeFilter, dt_s: float,
                 at: tuple[FloatBuf, int, FloatBuf, int] | None = None) -> None:
        super().__init__(at)
        pr, p = self._pr, self._p
        pr[p + _M_TILDE] = M_tilde
        pr[p + _ALPHA] = alpha
        pr[p + _INV_M] = 1.0 / M_tilde
        self._uf = LowPass(accel_filter, dt_s, (self._st, self._o + _UF, pr, p + _UFP))

    def hold(self, n: int) -> None:
        """Hold Ĥ for the next ``n`` updates (Ξ = 0): their ẍ spans a gap (gap policy).

        The u(t−Δt) filter keeps tracking the applied voltage meanwhile.
        """
        i = self._o + _HOLD
        self._st[i] = float(max(self._st[i], n))

    def applied(self, u_V: float) -> None:
        """Record the voltage that reached the plant this step (used next step as u(t−Δt))."""
        tde_applied(self._st, self._o, u_V)

    def update(self, xdd_prev: float) -> float:
        """Push ẍ(t−Δt) (µm/s², already filtered); return Ĥ + α·Ξ(t−Δt), µm/s²."""
        return float(tde_update(self._st, self._o, self._pr, self._p, xdd_prev))

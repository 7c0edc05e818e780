"""One controller step as one compiled call: the layout of a controller's containers and the law kernels.

A :class:`~puncture_rt.blocks.controllers.base.Controller` keeps its whole state in one flat
float container (:attr:`Controller.state`) and its parameters in another
(:attr:`Controller.params`). Each piece owns a slot at a fixed offset (the ``S_*`` and
``P_*`` constants below); the law in use is a code in ``params[P_LAW]``.
:func:`controller_step` is exactly ``Controller.step`` and :func:`controller_applied`
exactly ``Controller.applied``: the wrappers call them, and so does the loop's compiled
block. The six outputs are stored at the ``OUT_*`` indices of the state.

Every controller computes (eqs. 24, 26, 29–31)

    u = M̃·(Q − (Ĥ + α·Ξ(t−Δt)) − k̂·sign(s))

and differs only in how s and Q come from the errors (its manifold and reaching law).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from puncture_rt.blocks.controllers.adaptive import GAIN_PARAMS, GAIN_STATE, gain_update
from puncture_rt.blocks.controllers.filters import DIFF_PARAMS, DIFF_STATE, diff_update
from puncture_rt.blocks.controllers.impedance import (ZF_E_FL_DOT, ZF_PARAMS, ZF_STATE, ZF_UPSILON, ZF_Z_DOT_PREV,
                                               ZF_Z_PREV, zf_update)
from puncture_rt.blocks.controllers.manifolds import (IMP_MANIFOLD_PARAMS, ITSM_PARAMS, MANIFOLD_DRIVE, MANIFOLD_STATE,
                                               impedance_manifold_update, itsm_update, sign)
from puncture_rt.blocks.controllers.reaching import REACH_PARAMS, REACH_STATE, reach_update
from puncture_rt.blocks.controllers.tde import TDE_H_HAT, TDE_PARAMS, TDE_STATE, TDE_U_PREV, TDE_XI, tde_update
from puncture_rt.core.compile import jit
from puncture_rt.core.compile.jit import FloatBuf, njit

# ---- law codes (params[P_LAW]) ---------------------------------------------------------
LAW_TDIC = 0
LAW_ARTDIC = 1
LAW_ARETDIC_I = 2
LAW_ARETDIC = 3
LAW_ARETDIC_NOZDOT = 4

# ---- state layout -----------------------------------------------------------------------
OUT_U_V = 0
OUT_S = 1
OUT_SIGMA = 2
OUT_K_HAT = 3
OUT_H_HAT = 4
OUT_XI = 5
#: number of outputs, stored first
N_OUT = 6
S_DIFF = N_OUT
S_TDE = S_DIFF + DIFF_STATE
S_GAIN = S_TDE + TDE_STATE
S_MANIFOLD = S_GAIN + GAIN_STATE          # ITSM or TDIC's impedance manifold
S_ZF = S_MANIFOLD + MANIFOLD_STATE
S_REACH = S_ZF + ZF_STATE
STATE_SIZE = S_REACH + REACH_STATE

# ---- params layout ----------------------------------------------------------------------
P_LAW = 0
P_M = 1                                   # M̃ of the law, V·s²/µm
P_DIFF = 2
P_TDE = P_DIFF + DIFF_PARAMS
P_GAIN = P_TDE + TDE_PARAMS
P_ITSM = P_GAIN + GAIN_PARAMS
P_IMP = P_ITSM + ITSM_PARAMS
P_ZF = P_IMP + IMP_MANIFOLD_PARAMS
P_REACH = P_ZF + ZF_PARAMS
PARAMS_SIZE = P_REACH + REACH_PARAMS


# absolute indices the law reads from its pieces' slots
_DRIVE = S_MANIFOLD + MANIFOLD_DRIVE
_UPSILON = P_ZF + ZF_UPSILON
_E_FL_DOT = S_ZF + ZF_E_FL_DOT
_Z_PREV = S_ZF + ZF_Z_PREV
_Z_DOT_PREV = S_ZF + ZF_Z_DOT_PREV
_U_PREV = S_TDE + TDE_U_PREV
_H_HAT = S_TDE + TDE_H_HAT
_XI = S_TDE + TDE_XI


@njit
def controller_step(st: FloatBuf, pr: FloatBuf, x_um: float, f_uN: float, xd_um: float, xd_dot: float,
                    xd_ddot: float, fd_uN: float) -> float:
    """One control step (``Controller.step``): return u (V); the outputs go to ``st[OUT_*]``.

    The law is chosen by ``pr[P_LAW]``: TDIC (eq. 29) uses the impedance manifold and
    Q = ẍ_d − m_d⁻¹(b_d·ė_p + k_d·e_p + k_f·e_f), σ-like output ė_p; the z-based laws
    (eqs. 24/26, 30, 31) use the z filter, the ITSM on v = z (ARTDIC, ARETDIC_I) or
    v = σ = z + z(t−Δt) (ARETDIC, with −ż(t−Δt) in Q unless ARETDIC_NoZdot) and the
    super-twisting reaching law: Q = ẍ_d − Υ·ė_p − ė_fl [− ż(t−Δt)] + reach(s) − drive.

    Parameters
    ----------
    st, pr
        The controller's state and params containers.
    x_um, f_uN
        Measured position (µm) and force (µN).
    xd_um, xd_dot, xd_ddot
        Desired position (µm), velocity (µm/s), acceleration (µm/s²).
    fd_uN
        Desired force, µN.
    """
    e_p = x_um - xd_um
    e_f = f_uN - fd_uN
    v, a_prev = diff_update(st, S_DIFF, pr, P_DIFF, x_um)
    e_p_dot = v - xd_dot
    comp = tde_update(st, S_TDE, pr, P_TDE, a_prev)
    law = pr[P_LAW]
    if law == LAW_TDIC:
        s = impedance_manifold_update(st, S_MANIFOLD, pr, P_IMP, e_p, e_p_dot, e_f)
        q = xd_ddot - st[_DRIVE]
        sig_ = e_p_dot
    else:
        z = zf_update(st, S_ZF, pr, P_ZF, e_p, e_p_dot, e_f)
        q = xd_ddot - pr[_UPSILON] * e_p_dot - st[_E_FL_DOT]
        if law >= LAW_ARETDIC:
            sig_ = z + st[_Z_PREV]        # σ = z + z(t−Δt)
            if law == LAW_ARETDIC:
                q -= st[_Z_DOT_PREV]      # −ż(t−Δt), eq. 20
        else:
            sig_ = z
        s = itsm_update(st, S_MANIFOLD, pr, P_ITSM, sig_)
        q += reach_update(st, S_REACH, pr, P_REACH, s) - st[_DRIVE]
    k = gain_update(st, S_GAIN, pr, P_GAIN, s)
    u = pr[P_M] * (q - comp - k * sign(s))
    st[_U_PREV] = u  # TDE's u(t−Δt), until the loop reports what was really applied
    st[OUT_U_V] = u
    st[OUT_S] = s
    st[OUT_SIGMA] = sig_
    st[OUT_K_HAT] = k
    st[OUT_H_HAT] = st[_H_HAT]
    st[OUT_XI] = st[_XI]
    return u


@njit
def controller_applied(st: FloatBuf, pr: FloatBuf, u_V: float) -> None:
    """Feed back the voltage that reached the plant (``Controller.applied``); TDE uses it next step."""
    st[_U_PREV] = u_V


_ENTRIES: dict[str, Any] = {}


def step_entry() -> tuple[Callable[..., float], Callable[..., None]]:
    """(:func:`controller_step`, :func:`controller_applied`) as the cheapest callables from Python.

    JIT-compiled: their machine-code entry points for the containers' one signature
    (:func:`puncture_rt.core.compile.jit.entry_point`). Compiled ahead of time, or interpreted: the
    functions themselves.
    """
    if not _ENTRIES:
        c = np.zeros(1)  # for its type: the containers' (float64, 1-D, C-contiguous); not from an arena
        _ENTRIES["step"] = jit.entry_point(controller_step, c, c, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        _ENTRIES["applied"] = jit.entry_point(controller_applied, c, c, 0.0)
    return _ENTRIES["step"], _ENTRIES["applied"]

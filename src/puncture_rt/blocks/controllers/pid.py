"""``pid``: a plain PID force/position law, the benchmark that shares nothing with the paper's skeleton.

No time-delay estimate, no manifold, no adaptive gain: a PID on one error that weighs the
force error against the position error (a hybrid force/position law; ``force_weight = 0``
makes it a position PID)::

    e   = (x − x_d) + w·(f − f_d)                                       µm          (P1)
    ė_f = a·ė_f(t−Δt) + (1 − a)·(e − e(t−Δt))/Δt,  a = exp(−2π·f_c·Δt)   µm/s        (P2)
    u   = u_I − k_p·e − k_d·ė_f                                          V           (P3)
    u_I ← u_I − k_i·e·Δt                                                  V           (P4)
    u_I ← u_I + (Δt/T_t)·(u_applied − u)                                  V           (P5)

(P4) runs after (P3), so u_I is the integral of the errors before this step. (P5) is the
back-calculation anti-windup: when the supervisor's limits change the command, the
integral is pulled toward what was really applied with the time constant T_t (the
tick reports the applied voltage after every step). At START the integral is the
voltage applied then (u_I = u_safe: bumpless take-over), and the derivative is primed
from the first sample (no kick). Across a gap (``loop.gap_policy = "hold"``) the
derivative is re-primed from the next sample; the integral carries on.

The phase impedance does not enter the law: an impedance change at a phase boundary
leaves it as it is (``bumpless`` too). Parameters are the run file's ``[controllers.pid]``.

Recorded signals (the sample's ``s, sigma, k_hat, h_hat, xi`` slots): the error e (µm), its
filtered derivative ė_f (µm/s), and the three terms of u: P = −k_p·e, I = u_I, D = −k_d·ė_f (V).
"""

from __future__ import annotations

import math

from pydantic import Field

from puncture_rt.config import laws as registry
from puncture_rt.config._base import Model
from puncture_rt.config.controller import Gains, Impedance
from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.blocks.controllers.kernel import N_OUT, OUT_H_HAT, OUT_K_HAT, OUT_S, OUT_SIGMA, OUT_U_V, OUT_XI
from puncture_rt.core.compile.jit import FloatBuf, njit

#: the law's code at params[0] (blocks.controllers.dispatch)
LAW_PID = 5

# ---- state layout (outputs first, as every law) --------------------------------------------
S_E_PREV = N_OUT       #: e(t−Δt), µm
S_D = N_OUT + 1        #: ė_f, µm/s
S_UI = N_OUT + 2       #: u_I, V
S_U = N_OUT + 3        #: u of the last step (before limits), V
S_PRIMED = N_OUT + 4   #: 1.0 once e(t−Δt) holds a sample
STATE_SIZE = N_OUT + 5

# ---- params layout --------------------------------------------------------------------------
P_LAW = 0
P_KP = 1        #: k_p, V/µm
P_KI = 2        #: k_i, V/(µm·s)
P_KD = 3        #: k_d, V·s/µm
P_A = 4         #: the derivative filter's a (P2)
P_W = 5         #: w, µm/µN
P_DT = 6        #: Δt, s
P_TRACK = 7     #: Δt/T_t (P5)
PARAMS_SIZE = 8


class PidGains(Model):
    """``[controllers.pid]``: the PID law's gains. Units: µm, µN, V, s."""

    kp_V_per_um: float = Field(0.1, ge=0.0, le=1e9, description="k_p, proportional gain, V/µm (≥ 0)")
    ki_V_per_um_s: float = Field(50.0, ge=0.0, le=1e9, description="k_i, integral gain, V/(µm·s) (≥ 0)")
    kd_V_s_per_um: float = Field(0.0005, ge=0.0, le=1e9, description="k_d, derivative gain, V·s/µm (≥ 0)")
    d_cutoff_hz: float = Field(500.0, gt=0.0, le=1e9, description="f_c, low-pass on the derivative (P2), Hz")
    force_weight_um_per_uN: float = Field(0.0, ge=0.0, le=1e9, description="w, weight of the force error in e "
                                          "(P1), µm/µN; 0: a position PID")
    tracking_s: float = Field(0.01, gt=0.0, le=1e9, description="T_t, anti-windup tracking time (P5), s")


@njit
def pid_step(st: FloatBuf, pr: FloatBuf, x_um: float, f_uN: float, xd_um: float, xd_dot: float,
             xd_ddot: float, fd_uN: float) -> float:
    """One PID step, eqs. P1–P4: return u (V); outputs to ``st[OUT_*]`` (e, ė_f, P, I, D)."""
    e = (x_um - xd_um) + pr[P_W] * (f_uN - fd_uN)
    if st[S_PRIMED] < 0.5:
        st[S_E_PREV] = e
        st[S_D] = 0.0
        st[S_PRIMED] = 1.0
    a = pr[P_A]
    d = a * st[S_D] + (1.0 - a) * (e - st[S_E_PREV]) / pr[P_DT]
    u_p = -pr[P_KP] * e
    u_d = -pr[P_KD] * d
    u_i = st[S_UI]
    u = u_i + u_p + u_d
    st[S_D] = d
    st[S_E_PREV] = e
    st[S_UI] = u_i - pr[P_KI] * e * pr[P_DT]
    st[S_U] = u
    st[OUT_U_V] = u
    st[OUT_S] = e
    st[OUT_SIGMA] = d
    st[OUT_K_HAT] = u_p
    st[OUT_H_HAT] = u_i
    st[OUT_XI] = u_d
    return u


@njit
def pid_applied(st: FloatBuf, pr: FloatBuf, u_V: float) -> None:
    """The voltage that reached the plant: back-calculation anti-windup, eq. P5."""
    st[S_UI] += pr[P_TRACK] * (u_V - st[S_U])
    st[S_U] = u_V


class PID(Controller):
    """The PID force/position law (module docstring, eqs. P1–P5)."""

    name = "pid"
    law = LAW_PID
    state_size = STATE_SIZE
    params_size = PARAMS_SIZE
    step_kernel = pid_step
    applied_kernel = pid_applied

    def __init__(self, gains: Gains, impedance: Impedance, params: Model | None = None) -> None:
        if params is None:
            params = PidGains()
        if not isinstance(params, PidGains):
            raise TypeError(f"the pid law takes PidGains, not {type(params).__name__}")
        self.pid = params
        super().__init__(gains, impedance, params)

    def _build_law(self, impedance: Impedance) -> None:
        g, dt = self.pid, self.gains.dt_s
        pr = self.params
        pr[P_KP] = g.kp_V_per_um
        pr[P_KI] = g.ki_V_per_um_s
        pr[P_KD] = g.kd_V_s_per_um
        pr[P_A] = math.exp(-2.0 * math.pi * g.d_cutoff_hz * dt)
        pr[P_W] = g.force_weight_um_per_uN
        pr[P_DT] = dt
        pr[P_TRACK] = min(dt / g.tracking_s, 1.0)

    def _start(self, u_V: float) -> None:
        """Bumpless take-over: the integral starts at the voltage applied now."""
        self.state[S_UI] = u_V
        self.state[S_U] = u_V

    def on_gap(self, missed: int) -> None:
        """Re-prime the derivative from the next sample; the integral carries on."""
        self.state[S_PRIMED] = 0.0

    def _set_impedance(self, impedance: Impedance) -> None:
        """The phase impedance does not enter the law."""

    def _restart(self) -> None:
        """Nothing to restart: the integral describes the plant's operating point."""


LAW = registry.register(registry.Law(
    name="pid", summary="plain PID on e = (x − x_d) + w·(f − f_d), back-calculation anti-windup (benchmark)",
    controller=PID, params=PidGains, color="tab:olive",
    signals={"s": "e = (x − x_d) + w·(f − f_d), µm", "sigma": "ė, low-pass filtered, µm/s",
             "k_hat": "P term −k_p·e, V", "h_hat": "I term u_I, V", "xi": "D term −k_d·ė, V"},
    tuning=("controllers.pid.kp_V_per_um", "controllers.pid.ki_V_per_um_s", "controllers.pid.kd_V_s_per_um")))

"""``ff_p``: a user's control law outside puncture-rt, registered through an entry point.

A static plant inverse as feedforward plus a proportional correction on the position error
(docs/controllers.md, "Writing a law as a plugin")::

    u = x_d / G − k_p·(x − x_d)          V        (F1)

The module is the whole plugin: its parameter model (``[controllers.ff_p]`` in a run file),
its state layout, its step kernel (``@njit``: compiled by numba, or run as Python with
``PUNCTURE_RT_JIT=0``), the recorded signals and the :class:`~puncture_rt.config.laws.Law`
that names them. ``pip install -e examples/my_law`` makes ``--controller ff_p`` available.
"""

from __future__ import annotations

from pydantic import Field

from puncture_rt.blocks.controllers.base import Controller
from puncture_rt.config._base import Model
from puncture_rt.config.controller import Gains, Impedance
from puncture_rt.config.laws import Law
from puncture_rt.core.compile.jit import FloatBuf, njit

# state: the six outputs every law keeps first (u, then the recorded s, sigma, k_hat, h_hat, xi)
OUT_U, OUT_E, OUT_FF, OUT_P = 0, 1, 2, 3
STATE_SIZE = 6
# params (params[0] is the package's dispatch code: a plugin leaves it alone)
P_INV_G, P_KP = 1, 2
PARAMS_SIZE = 3


class FfPGains(Model):
    """``[controllers.ff_p]``."""

    plant_gain_um_per_V: float = Field(1.0, gt=0.0, le=1e9, description="G, the stage's static gain, µm/V")
    kp_V_per_um: float = Field(0.1, ge=0.0, le=1e9, description="k_p, proportional gain, V/µm")


@njit
def ff_p_step(st: FloatBuf, pr: FloatBuf, x_um: float, f_uN: float, xd_um: float, xd_dot: float,
              xd_ddot: float, fd_uN: float) -> float:
    """Eq. F1: return u (V); the error (µm), feedforward and P term (V) to the recorded slots."""
    e = x_um - xd_um
    ff = xd_um * pr[P_INV_G]
    p = -pr[P_KP] * e
    u = ff + p
    st[OUT_U] = u
    st[OUT_E] = e
    st[OUT_FF] = ff
    st[OUT_P] = p
    return u


@njit
def ff_p_applied(st: FloatBuf, pr: FloatBuf, u_V: float) -> None:
    """Nothing to feed back: the law has no memory."""


class FfP(Controller):
    """The ff_p law's controller: containers, kernels, and the lifecycle hooks (none needed here)."""

    name = "ff_p"
    state_size = STATE_SIZE
    params_size = PARAMS_SIZE
    step_kernel = ff_p_step
    applied_kernel = ff_p_applied

    def __init__(self, gains: Gains, impedance: Impedance, params: Model | None = None) -> None:
        self.ffp = params if isinstance(params, FfPGains) else FfPGains()
        super().__init__(gains, impedance, params)

    def _build_law(self, impedance: Impedance) -> None:
        self.params[P_INV_G] = 1.0 / self.ffp.plant_gain_um_per_V
        self.params[P_KP] = self.ffp.kp_V_per_um

    def _start(self, u_V: float) -> None:
        pass

    def on_gap(self, missed: int) -> None:
        pass

    def _set_impedance(self, impedance: Impedance) -> None:
        pass

    def _restart(self) -> None:
        pass


LAW = Law(name="ff_p", summary="example plugin: plant-inverse feedforward + P on the position error",
          controller=FfP, params=FfPGains, color="tab:brown",
          signals={"s": "e = x − x_d, µm", "sigma": "feedforward x_d/G, V", "k_hat": "P term −k_p·e, V"},
          tuning=("controllers.ff_p.kp_V_per_um",))

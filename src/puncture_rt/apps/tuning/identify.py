"""Identify the stage: static gain G, first resonance ωn, damping ζ, and so M = 1/(G·ωn²).

An open-loop step, out of contact, under the supervisor's checks and limits:

1. ramp the piezo voltage slowly from the safe voltage up to a bias ``bias_V``, and hold;
2. step it by ``step_V`` and hold while the stage rings down;
3. ramp back to the safe voltage.

G is the step's rise in the mean position over the step: Δx/Δu (µm/V). A PZT stack's
hysteresis makes a small step near 0 V read low (the Bouc–Wen state follows u with slope
A ≈ 0.3 there); on the rising branch far enough from the last reversal it saturates, and
the incremental gain approaches the linear stage's G. Hence the bias (default 60 % of
the amplifier's maximum), well up the rising branch. During the ring-down u is constant,
so the hysteresis state is frozen and the ringing is the linear stage's: ωd from the
spacing of its extrema, ζ·ωn from the exponential decay of their size, ωn = √(ωd² +
(ζωn)²). M = m/T_em = 1/(G·ωn²) in V·s²/µm is the true value TDE's M̃ is compared with.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.rig import Backend, RigConfig
from puncture_rt.core.errors import PunctureError, UsageError
from puncture_rt.hal.base import Measurement, Status
from puncture_rt.hal.rig import make_rig
from puncture_rt.blocks.supervisor import Supervisor


class IdentificationError(PunctureError, RuntimeError):
    """The identification experiment stopped (a supervisor check, contact) or could not fit."""

    exit_code = 4

    def __init__(self, *, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"identify stopped: {reason}: {detail}")


@dataclass(frozen=True, slots=True)
class Identification:
    """Estimated stage parameters (and how they were measured)."""

    static_gain_um_per_V: float
    resonance_hz: float
    damping_ratio: float
    M: float
    bias_V: float
    step_V: float
    extrema_used: int
    rig: str

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return asdict(self)


def out_of_contact(rig: RigConfig) -> RigConfig:
    """The simulated rig with its contact surface moved out of the stage's reach (1 m away)."""
    if rig.sim is None:
        return rig
    env = rig.sim.environment.model_copy(update={"x_e_um": 1.0e6})
    return rig.model_copy(update={"sim": rig.sim.model_copy(update={"environment": env})})


def _plan(u_safe: float, bias: float, step: float, dt: float, ramp_s: float, hold_s: float,
          ring_s: float, down_slew: float) -> tuple[np.ndarray, int, int, int]:
    """Voltage per tick, and the tick indices where the hold, the step and the ramp-down start."""
    n_ramp = max(1, round(ramp_s / dt))
    n_hold = round(hold_s / dt)
    n_ring = round(ring_s / dt)
    top = bias + step
    n_down = max(1, math.ceil(abs(top - u_safe) / (down_slew * dt)))
    u = np.concatenate([
        u_safe + (bias - u_safe) * np.arange(1, n_ramp + 1) / n_ramp,
        np.full(n_hold, bias),
        np.full(n_ring, top),
        top + (u_safe - top) * np.arange(1, n_down + 1) / n_down,
    ])
    return u, n_ramp, n_ramp + n_hold, n_ramp + n_hold + n_ring


def voltage_problem(cfg: LoadedConfig, bias_V: float | None, step_V: float) -> str | None:
    """Why the step from ``bias_V`` by ``step_V`` cannot be commanded on this rig (None: it can).

    Both the bias and bias + step must lie in the amplifier's range (NaN never does).
    """
    sup = Supervisor(cfg.run.supervisor, cfg.rig, cfg.run.gains.dt_s)
    bias = 0.6 * sup.u_max if bias_V is None else bias_V
    if sup.u_min <= bias <= sup.u_max and sup.u_min <= bias + step_V <= sup.u_max:
        return None
    return (f"bias {bias:g} V and bias + step {bias + step_V:g} V must lie in the amplifier's "
            f"[{sup.u_min:g}, {sup.u_max:g}] V")


def identify(cfg: LoadedConfig, *, bias_V: float | None = None, step_V: float = 5.0, ramp_s: float = 0.2,
             hold_s: float = 0.3, ring_s: float = 0.3, contact_uN: float = 20.0) -> Identification:
    """Run the step experiment on the configured rig and fit G, ωn and ζ.

    Parameters
    ----------
    cfg
        Run + rig configuration; the supervisor limits and Δt come from the run.
        On the simulated rig, call with :func:`out_of_contact` applied to the rig.
    bias_V
        Voltage the step starts from, V; default 60 % of the amplifier's maximum.
    step_V
        Step size, V.
    ramp_s, hold_s, ring_s
        Ramp to the bias, hold before the step, and ring-down after it, s.
    contact_uN
        |f| above this during the experiment means the needle touches something: stop.

    Raises
    ------
    UsageError
        ``bias_V`` or ``bias_V + step_V`` is outside the amplifier's range (:func:`voltage_problem`).
    IdentificationError
        A supervisor check tripped, contact was seen, or the ring-down could not be fitted.
    """
    run = cfg.run
    dt = run.gains.dt_s
    sup = Supervisor(run.supervisor, cfg.rig, dt)
    u_safe = run.supervisor.safe_voltage_V
    bias = 0.6 * sup.u_max if bias_V is None else bias_V
    why = voltage_problem(cfg, bias_V, step_V)
    if why is not None:  # bad arguments, not a fault of the experiment: exit 2, not 4
        raise UsageError(option="bias_V", value=bias, rule=why)
    plan, i_hold, i_step, i_down = _plan(u_safe, bias, step_V, dt, ramp_s, hold_s, ring_s,
                                         run.supervisor.stop_slew_V_per_s)
    period_ns = round(dt * 1e9)
    rig = make_rig(cfg.rig, seed=run.seed, period_ns=period_ns)
    lockstep = cfg.rig.backend is Backend.SIM
    x = np.full(len(plan), np.nan)
    m = Measurement()
    sup.reset_output(u_safe)
    stop: tuple[str, str] | None = None
    rig.open()
    try:
        t0 = time.monotonic_ns()
        u = u_safe
        for k in range(len(plan)):
            if rig.hardware_paced:
                rig.wait_sample()
            elif not lockstep:
                _sleep_until(t0 + k * period_ns)
            st = rig.read(k * period_ns, m)
            fault = sup.check_inputs(m, st, k)
            if fault is not None:
                stop = (fault.check, f"value {fault.value:g}, limit {fault.limit:g} at {k * dt:.4f} s")
                break
            if abs(m.f_uN) > contact_uN and k < i_down:
                stop = ("contact", f"|f| = {abs(m.f_uN):.1f} µN > {contact_uN:g} µN at {k * dt:.4f} s; "
                        "move the needle out of contact")
                break
            x[k] = m.x_um
            u, _ = sup.limit(float(plan[k]))
            if rig.write(u) is not Status.OK:
                stop = ("hal_write_error", f"at {k * dt:.4f} s")
                break
        if stop is not None:
            _ramp_down(rig, u, u_safe, run.supervisor.stop_slew_V_per_s * dt, period_ns, lockstep)
    finally:
        rig.close()
    if stop is not None:
        raise IdentificationError(reason=stop[0], detail=stop[1])
    return fit_step(x, dt, i_hold=i_hold, i_step=i_step, i_down=i_down, step_V=step_V, bias_V=bias,
                    rig=cfg.rig.name)


def _sleep_until(t_ns: int) -> None:
    d = t_ns - time.monotonic_ns()
    if d > 0:
        time.sleep(d * 1e-9)


def _ramp_down(rig: object, u: float, u_safe: float, step: float, period_ns: int, lockstep: bool) -> None:
    from puncture_rt.hal.rig import Rig

    assert isinstance(rig, Rig)
    m = Measurement()
    k = 0
    while u != u_safe:
        d = u_safe - u
        u = u_safe if abs(d) <= step else u + math.copysign(step, d)
        rig.read(k * period_ns, m)
        rig.write(u)
        k += 1
        if not lockstep:
            time.sleep(period_ns * 1e-9)


def fit_step(x: np.ndarray, dt: float, *, i_hold: int, i_step: int, i_down: int, step_V: float,
             bias_V: float, rig: str = "") -> Identification:
    """Fit G, ωn, ζ from the recorded positions of the step experiment (see the module docstring)."""
    tail = max(10, (i_step - i_hold) // 3)
    x0 = float(np.mean(x[i_step - tail:i_step]))
    x1 = float(np.mean(x[i_down - tail:i_down]))
    gain = (x1 - x0) / step_V
    y = x[i_step:i_down - tail] - x1
    noise = float(np.std(x[i_step - tail:i_step]))
    # zero crossings give the half periods; the largest |y| between two crossings, the decay
    neg = y < 0
    idx = np.nonzero(neg[1:] != neg[:-1])[0] + 1
    cross: list[float] = []
    for i in idx:
        tc = i - 1 + y[i - 1] / (y[i - 1] - y[i])   # linear interpolation, in samples
        if cross and tc - cross[-1] < 5:
            continue   # noise re-crossing right after a true crossing
        cross.append(float(tc))
    t_ext: list[float] = []
    a_ext: list[float] = []
    first = 0.0
    for c0, c1 in zip(cross[:-1], cross[1:]):
        seg = np.abs(y[math.ceil(c0):math.floor(c1) + 1])
        if len(seg) == 0:
            continue
        amp = float(seg.max())
        first = first or amp
        if amp < max(20.0 * noise, 0.15 * first):
            break
        t_ext.append(0.5 * (c0 + c1) * dt)
        a_ext.append(amp)
    if len(t_ext) < 4 or gain <= 0:
        raise IdentificationError(reason="fit", detail=f"only {len(t_ext)} ring-down extrema above the noise "
                                  f"(gain {gain:.3g} µm/V); use a larger step")
    t_arr, a_arr = np.array(t_ext), np.array(a_ext)
    half = float(np.mean(np.diff(t_arr)))
    wd = math.pi / half
    slope = float(np.polyfit(t_arr, np.log(a_arr), 1)[0])
    sigma = -slope
    wn = math.sqrt(wd * wd + sigma * sigma)
    zeta = sigma / wn
    return Identification(static_gain_um_per_V=gain, resonance_hz=wn / (2 * math.pi), damping_ratio=zeta,
                          M=1.0 / (gain * wn * wn), bias_V=bias_V, step_V=step_V, extrema_used=len(t_arr),
                          rig=rig)

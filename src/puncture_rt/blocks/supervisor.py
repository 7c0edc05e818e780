"""The safety supervisor: per-tick input checks, output limits, deadline watchdogs, session checks.

Every limit comes from the run's ``[supervisor]`` table or the rig file (amplifier
range). A tripped check returns a :class:`Fault` naming the check, the value and the
limit; the body then puts the output in the safe state and the run stops.

The checks are kernels over two flat float containers (:attr:`Supervisor.state`,
:attr:`Supervisor.params`), compiled by :mod:`puncture_rt.core.compile.jit` or run as Python: a kernel
returns a fault code (0: none; :data:`FAULT_CHECKS` names it) and stores the offending
value and the limit at ``state[FAULT_VALUE]``, ``state[FAULT_LIMIT]``.

The session checks (:func:`supervisor_observe`: sustained saturation, chatter, a force
tracking-error envelope, a k̂ bound; docs/session.md argues each limit) watch what a person
watching the scope would see. They run after the command is limited, over windows kept in
the state container (a ring of limited flags, exponentially weighted mean squares): no
allocation per tick. A tripped session check is latched and reported by the next tick's
:func:`supervisor_check_inputs`, like a non-finite command, so the loop has one place
where a check stops it.
"""

from __future__ import annotations

import math

from puncture_rt.blocks.fault import (  # noqa: F401 - re-exported: the kernels and importers use them here
    FAULT_CHATTER, FAULT_CHECKS, FAULT_COMMAND_NONFINITE, FAULT_FORCE_ERROR_ENVELOPE,
    FAULT_FORCE_LIMIT, FAULT_FORCE_NAN, FAULT_FORCE_OUT_OF_RANGE, FAULT_FORCE_STUCK,
    FAULT_HAL_READ_ERROR, FAULT_HAL_WRITE_ERROR, FAULT_K_HAT_BOUND, FAULT_MISSED_DEADLINES, FAULT_NONE,
    FAULT_POSITION_ENVELOPE, FAULT_POSITION_INVALID, FAULT_POSITION_NAN, FAULT_POSITION_STUCK,
    FAULT_SATURATION, FAULT_SUCCESS_RATE, Fault, blackbox_range, fault_line)
from puncture_rt.core.compile import jit
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import SupervisorLimits
from puncture_rt.hal.base import Measurement, Status
from puncture_rt.core.compile.jit import FloatBuf


# --- state container slots (Supervisor.state) --------------------------------------------
_LAST_U = 0           # the last output, V (the slew limiter's reference)
_LAST_F = 1           # the previous force and position (stuck-sensor checks)
_LAST_X = 2
_SAME_F = 3           # consecutive identical force / position samples
_SAME_X = 4
_MISSED_RUN = 5       # consecutive missed deadlines
_WI = 6               # next slot of the success-rate window
_LATE_IN_WINDOW = 7   # late ticks in the window
LIMITED_COUNT = 8     # ticks whose command limit() changed (a run total)
_SEQ0 = 9             # seq of the first timed tick (−1: none yet)
_BAD_U_SET = 10       # 1.0: limit() saw a non-finite command; check_inputs trips on it
_BAD_U = 11           # that command
FAULT_VALUE = 12      # the tripping check's value and limit
FAULT_LIMIT = 13
_PEND_CODE = 14       # a session check that tripped (0: none), its value and limit: reported next tick
_PEND_VALUE = 15
_PEND_LIMIT = 16
_SAT_I = 17           # next slot of the saturation ring
_SAT_COUNT = 18       # limited ticks in the ring
_SAT_SEEN = 19        # ticks observed since activation (the ring is judged once full)
_HP1_Y = 20           # chatter: the two high-pass sections' outputs and previous inputs
_HP1_X = 21
_HP2_Y = 22
_HP2_X = 23
CHATTER_MS = 24       # chatter: exponentially weighted mean square of high-passed u, V²
ERROR_MS = 25         # envelope: exponentially weighted mean square of the force error, µN²
_WINDOW = 26          # the success-rate window, 1.0 per late tick: slots _WINDOW .. _WINDOW + n − 1;
#                       then the saturation ring, 1.0 per limited tick (params[_SAT_RING0] ...)

# --- params container slots (Supervisor.params) -------------------------------------------
_U_MIN = 0            # amplifier output range, V
_U_MAX = 1
_DU_MAX = 2           # slew limit per tick, V
_MISSED_MAX = 3       # consecutive missed deadlines that trip
_SUCCESS_MIN = 4      # least on-time fraction in the window
_WINDOW_N = 5         # window length, ticks
_FORCE_MAX = 6        # |f| limit, µN
_POS_MIN = 7          # position envelope, µm
_POS_MAX = 8
_STUCK_N = 9          # identical samples that trip (0: off)
_SAT_MAX = 10         # saturation: largest share of limited ticks in the ring (≥ 1: off)
_SAT_N = 11           # ring length, ticks
_SAT_RING0 = 12       # ring's first slot in the state
_HP_A = 13            # chatter: each high-pass section's pole, τ/(τ + Δt)
_CH_ALPHA = 14        # chatter: weight of a new sample in the mean square, Δt/τ_w
_CH_MAX = 15          # chatter: rms limit, V
_EF_ALPHA = 16        # envelope: weight of a new sample, Δt/τ_w
_EF_MAX = 17          # envelope: rms limit, µN
_K_HAT_MAX = 18       # k̂ bound, µm/s²
_PR_SIZE = 19

@jit.njit
def _trip(st: FloatBuf, code: int, value: float, limit: float) -> int:
    st[FAULT_VALUE] = value
    st[FAULT_LIMIT] = limit
    return code


@jit.njit
def supervisor_check_timing(st: FloatBuf, pr: FloatBuf, missed: int, seq: int) -> int:
    """Deadline watchdogs: N consecutive missed ticks, and the on-time rate in a window.

    Parameters
    ----------
    st, pr
        The supervisor's state and params.
    missed
        Deadlines missed before this tick.
    seq
        This tick's sequence number.

    Returns
    -------
    int
        ``FAULT_NONE``, ``FAULT_MISSED_DEADLINES`` or ``FAULT_SUCCESS_RATE`` (value and
        limit at ``st[FAULT_VALUE]``, ``st[FAULT_LIMIT]``).
    """
    late = 1 if missed > 0 else 0
    st[_MISSED_RUN] = st[_MISSED_RUN] + missed if late else 0.0
    n = pr[_WINDOW_N]
    wi = int(st[_WI])
    st[_LATE_IN_WINDOW] += late - st[_WINDOW + wi]
    st[_WINDOW + wi] = float(late)
    st[_WI] = float((wi + 1) % int(n))
    if st[_MISSED_RUN] >= pr[_MISSED_MAX]:
        return _trip(st, FAULT_MISSED_DEADLINES, st[_MISSED_RUN], pr[_MISSED_MAX])
    if st[_SEQ0] < 0.0:
        st[_SEQ0] = float(seq)
    if seq - st[_SEQ0] >= n:
        ok = 1.0 - st[_LATE_IN_WINDOW] / n
        if ok < pr[_SUCCESS_MIN]:
            return _trip(st, FAULT_SUCCESS_RATE, ok, pr[_SUCCESS_MIN])
    return FAULT_NONE


@jit.njit
def supervisor_check_inputs(st: FloatBuf, pr: FloatBuf, f_uN: float, x_um: float, f_valid: bool,
                            x_valid: bool, read_status: int) -> int:
    """Sensor validity, force limit, position envelope, stuck sensors, a non-finite last command.

    Parameters
    ----------
    st, pr
        The supervisor's state and params.
    f_uN, x_um
        The measurement, µN and µm.
    f_valid, x_valid
        The drivers' validity flags.
    read_status
        The HAL read status (0: OK).

    Returns
    -------
    int
        A fault code (``FAULT_NONE``: all checks passed), in the order the checks run;
        value and limit at ``st[FAULT_VALUE]``, ``st[FAULT_LIMIT]``.
    """
    if st[_BAD_U_SET] != 0.0:  # the controller's last command was NaN or ±inf
        return _trip(st, FAULT_COMMAND_NONFINITE, st[_BAD_U], 0.0)
    if st[_PEND_CODE] != 0.0:  # a session check tripped on the last command
        return _trip(st, int(st[_PEND_CODE]), st[_PEND_VALUE], st[_PEND_LIMIT])
    if read_status != 0:
        return _trip(st, FAULT_HAL_READ_ERROR, float(read_status), 0.0)
    f = f_uN
    x = x_um
    if f != f:
        return _trip(st, FAULT_FORCE_NAN, f, 0.0)
    if x != x:
        return _trip(st, FAULT_POSITION_NAN, x, 0.0)
    if not x_valid:
        return _trip(st, FAULT_POSITION_INVALID, x, 0.0)
    if not f_valid:
        return _trip(st, FAULT_FORCE_OUT_OF_RANGE, f, 0.0)
    if abs(f) > pr[_FORCE_MAX]:
        return _trip(st, FAULT_FORCE_LIMIT, f, pr[_FORCE_MAX])
    if x < pr[_POS_MIN]:
        return _trip(st, FAULT_POSITION_ENVELOPE, x, pr[_POS_MIN])
    if x > pr[_POS_MAX]:
        return _trip(st, FAULT_POSITION_ENVELOPE, x, pr[_POS_MAX])
    n = pr[_STUCK_N]
    if n != 0.0:
        st[_SAME_F] = st[_SAME_F] + 1.0 if f == st[_LAST_F] else 0.0
        st[_SAME_X] = st[_SAME_X] + 1.0 if x == st[_LAST_X] else 0.0
        st[_LAST_F] = f
        st[_LAST_X] = x
        if st[_SAME_F] >= n:
            return _trip(st, FAULT_FORCE_STUCK, st[_SAME_F], n)
        if st[_SAME_X] >= n:
            return _trip(st, FAULT_POSITION_STUCK, st[_SAME_X], n)
    return FAULT_NONE


@jit.njit
def supervisor_limit(st: FloatBuf, pr: FloatBuf, u_V: float) -> tuple[float, bool]:
    """Apply the slew limit, then the amplifier's voltage range, to the command ``u_V``, V.

    A non-finite command holds the last output and is remembered: the next
    :func:`supervisor_check_inputs` trips ``command_nonfinite``.

    Returns
    -------
    tuple
        (u, V; whether u differs from ``u_V``). Counts limited ticks at ``st[LIMITED_COUNT]``.
    """
    u = u_V
    last = st[_LAST_U]
    if not math.isfinite(u):  # NaN/inf command: hold the last output, trip at the next check
        st[_BAD_U_SET] = 1.0
        st[_BAD_U] = u
        u = last
    lo = last - pr[_DU_MAX]
    hi = last + pr[_DU_MAX]
    if u < lo:
        u = lo
    elif u > hi:
        u = hi
    if u < pr[_U_MIN]:
        u = pr[_U_MIN]
    elif u > pr[_U_MAX]:
        u = pr[_U_MAX]
    st[_LAST_U] = u
    limited = u != u_V
    if limited:
        st[LIMITED_COUNT] += 1.0
    return u, limited


@jit.njit
def _pend(st: FloatBuf, code: int, value: float, limit: float) -> int:
    if st[_PEND_CODE] == 0.0:  # the first one that tripped is the one reported
        st[_PEND_CODE] = float(code)
        st[_PEND_VALUE] = value
        st[_PEND_LIMIT] = limit
    return code


@jit.njit
def supervisor_observe(st: FloatBuf, pr: FloatBuf, u_V: float, limited: bool, k_hat: float, e_f_uN: float) -> int:
    """Session checks on the command just limited: saturation, chatter, force-error envelope, k̂ bound.

    Each check is over a window kept in the state (docs/session.md argues the limits):

    - saturation: the share of limited ticks in the last ``params[_SAT_N]`` ticks (a ring);
    - chatter: the rms of u through two first-order high-pass sections at the cut-off,
      exponentially weighted over τ_w (``CHATTER_MS``);
    - envelope: the rms of the force error, exponentially weighted over τ_w (``ERROR_MS``);
      the caller passes 0 for phases without force control (k_f = 0);
    - k̂ bound: k̂ itself.

    A trip is latched (value, limit) and reported by the next :func:`supervisor_check_inputs`.

    Parameters
    ----------
    st, pr
        The supervisor's state and params.
    u_V
        The command after :func:`supervisor_limit`, V.
    limited
        Whether the limits changed it.
    k_hat
        The controller's k̂, µm/s².
    e_f_uN
        f − f_d, µN (0 where the phase does not control force).

    Returns
    -------
    int
        The fault code that tripped now, or ``FAULT_NONE``.
    """
    # saturation ring
    n = int(pr[_SAT_N])
    i = int(st[_SAT_I])
    slot = int(pr[_SAT_RING0]) + i
    lim = 1.0 if limited else 0.0
    st[_SAT_COUNT] += lim - st[slot]
    st[slot] = lim
    i += 1  # a compare, not a modulo: this runs every tick
    st[_SAT_I] = float(i if i < n else 0)
    st[_SAT_SEEN] += 1.0
    # chatter: u through two high-pass sections, then its weighted mean square
    a = pr[_HP_A]
    y1 = a * (st[_HP1_Y] + u_V - st[_HP1_X])
    st[_HP1_X] = u_V
    st[_HP1_Y] = y1
    y2 = a * (st[_HP2_Y] + y1 - st[_HP2_X])
    st[_HP2_X] = y1
    st[_HP2_Y] = y2
    st[CHATTER_MS] += pr[_CH_ALPHA] * (y2 * y2 - st[CHATTER_MS])
    st[ERROR_MS] += pr[_EF_ALPHA] * (e_f_uN * e_f_uN - st[ERROR_MS])
    if st[_PEND_CODE] != 0.0:
        return FAULT_NONE  # already latched
    if st[_SAT_SEEN] >= n:
        share = st[_SAT_COUNT] / n
        if share > pr[_SAT_MAX]:
            return _pend(st, FAULT_SATURATION, share, pr[_SAT_MAX])
    # mean squares against squared limits (both limits > 0): the rms (a sqrt) only on a trip
    ch_max = pr[_CH_MAX]
    if st[CHATTER_MS] > ch_max * ch_max:
        return _pend(st, FAULT_CHATTER, math.sqrt(st[CHATTER_MS]), ch_max)
    ef_max = pr[_EF_MAX]
    if st[ERROR_MS] > ef_max * ef_max:
        return _pend(st, FAULT_FORCE_ERROR_ENVELOPE, math.sqrt(st[ERROR_MS]), ef_max)
    if k_hat > pr[_K_HAT_MAX]:
        return _pend(st, FAULT_K_HAT_BOUND, k_hat, pr[_K_HAT_MAX])
    return FAULT_NONE

class Supervisor:
    """Checks run in a fixed order every tick; the first failing one trips.

    The per-tick state (last output, stuck-sensor counters, the deadline watchdogs'
    success-rate window, ...) lives in one float container, :attr:`state`; the limits in
    another, :attr:`params`. The checks are the kernels :func:`supervisor_check_timing`,
    :func:`supervisor_check_inputs` and :func:`supervisor_limit`, which these methods and
    the loop's compiled block both call.

    Parameters
    ----------
    limits
        The run's supervisor limits.
    rig
        Gives the amplifier output range (voltage limits).
    dt_s
        Control period, s (for the slew limit per tick).
    """

    __slots__ = ("lim", "u_min", "u_max", "du_max", "state", "params")

    def __init__(self, limits: SupervisorLimits, rig: RigConfig, dt_s: float) -> None:
        self.lim = limits
        self.u_min = rig.amplifier.out_min_V
        self.u_max = rig.amplifier.out_max_V
        self.du_max = limits.slew_max_V_per_s * dt_s
        pr = [0.0] * _PR_SIZE
        pr[_U_MIN] = self.u_min
        pr[_U_MAX] = self.u_max
        pr[_DU_MAX] = self.du_max
        pr[_MISSED_MAX] = float(limits.missed_deadlines_max)
        pr[_SUCCESS_MIN] = limits.success_min
        pr[_WINDOW_N] = float(limits.success_window)
        pr[_FORCE_MAX] = limits.force_max_uN
        pr[_POS_MIN] = limits.position_min_um
        pr[_POS_MAX] = limits.position_max_um
        pr[_STUCK_N] = float(limits.stuck_samples)
        n_sat = limits.saturation_window_ticks(dt_s)
        pr[_SAT_MAX] = limits.saturation_share_max
        pr[_SAT_N] = float(n_sat)
        pr[_SAT_RING0] = float(_WINDOW + limits.success_window)
        tau = 1.0 / (2.0 * math.pi * limits.chatter_cutoff_hz)
        pr[_HP_A] = tau / (tau + dt_s)
        pr[_CH_ALPHA] = min(1.0, dt_s / limits.chatter_window_s)
        pr[_CH_MAX] = limits.chatter_max_V
        pr[_EF_ALPHA] = min(1.0, dt_s / limits.force_error_window_s)
        pr[_EF_MAX] = limits.force_error_max_uN
        pr[_K_HAT_MAX] = limits.k_hat_max_um_s2
        #: the limits (``_U_MIN`` ...); constant for the run
        self.params: FloatBuf = jit.floats(pr)
        #: the per-tick state; rewritten in place, never replaced (the compiled block holds it)
        self.state: FloatBuf = jit.zeros(_WINDOW + limits.success_window + n_sat)
        self.state[_LAST_U] = limits.safe_voltage_V
        self.on_activate(limits.safe_voltage_V)

    @property
    def limited_count(self) -> int:
        """Ticks whose command :meth:`limit` changed (a run total)."""
        return int(self.state[LIMITED_COUNT])

    @property
    def _missed_run(self) -> int:
        """Consecutive missed deadlines so far."""
        return int(self.state[_MISSED_RUN])

    @property
    def _late_in_window(self) -> int:
        """Late ticks in the success-rate window."""
        return int(self.state[_LATE_IN_WINDOW])

    def reset_output(self, u_V: float) -> None:
        """Tell the slew limiter what the output currently is (and forget a bad command)."""
        st = self.state
        st[_LAST_U] = u_V
        st[_BAD_U_SET] = 0.0
        st[_BAD_U] = 0.0

    def on_activate(self, u_V: float) -> None:
        """Lifecycle hook (ARM, START, RECOVER): start the checks afresh from output ``u_V``, V.

        The slew limiter starts from ``u_V``; the deadline watchdogs (consecutive misses,
        the success-rate window) and the stuck-sensor counters forget the previous run.
        The limits and ``limited_count`` (a run total) are kept.
        """
        self.reset_output(u_V)
        st = self.state
        st[_LAST_F] = math.nan
        st[_LAST_X] = math.nan
        st[_SAME_F] = 0.0
        st[_SAME_X] = 0.0
        st[_MISSED_RUN] = 0.0
        n = len(st) - _WINDOW
        st[_WINDOW:] = jit.zeros(n)  # in place: same length, same container (both rings)
        for k in (_PEND_CODE, _PEND_VALUE, _PEND_LIMIT, _SAT_I, _SAT_COUNT, _SAT_SEEN, _HP1_Y, _HP2_Y,
                  CHATTER_MS, ERROR_MS):
            st[k] = 0.0
        st[_HP1_X] = u_V  # the high-pass starts from the output it is given, not from a step
        st[_HP2_X] = 0.0
        st[_WI] = 0.0
        st[_LATE_IN_WINDOW] = 0.0
        st[_SEQ0] = -1.0
        st[FAULT_VALUE] = 0.0
        st[FAULT_LIMIT] = 0.0

    def fault_from(self, code: int, t_ns: int, seq: int) -> Fault:
        st = self.state
        return Fault(FAULT_CHECKS[code], float(st[FAULT_VALUE]), float(st[FAULT_LIMIT]), t_ns, seq)

    def check_timing(self, missed: int, seq: int, t_ns: int) -> Fault | None:
        """Deadline watchdogs: N consecutive missed ticks, and the on-time rate in a window."""
        code = supervisor_check_timing(self.state, self.params, missed, seq)
        return None if code == FAULT_NONE else self.fault_from(code, t_ns, seq)

    def check_inputs(self, m: Measurement, status: Status, seq: int) -> Fault | None:
        """Sensor validity, force limit and position envelope."""
        code = supervisor_check_inputs(self.state, self.params, m.f_uN, m.x_um, m.f_valid, m.x_valid,
                                       0 if status is Status.OK else int(status))
        return None if code == FAULT_NONE else self.fault_from(code, m.t_ns, seq)

    def limit(self, u_V: float) -> tuple[float, bool]:
        """Apply the voltage range and slew limit; return (u, limited)."""
        u, limited = supervisor_limit(self.state, self.params, u_V)
        return u, limited

    def observe(self, u_V: float, limited: bool, k_hat: float, e_f_uN: float) -> int:
        """The session checks (:func:`supervisor_observe`); a trip is reported by the next :meth:`check_inputs`."""
        return int(supervisor_observe(self.state, self.params, u_V, limited, k_hat, e_f_uN))

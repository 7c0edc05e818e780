"""The safety supervisor: per-tick input checks, output limits, deadline watchdogs.

Every limit comes from the run's ``[supervisor]`` table or the rig file (amplifier
range). A tripped check returns a :class:`Fault` naming the check, the value and the
limit; the body then puts the output in the safe state and the run stops.

The checks are kernels over two flat float containers (:attr:`Supervisor.state`,
:attr:`Supervisor.params`), compiled by :mod:`puncture_rt.core.compile.jit` or run as Python: a kernel
returns a fault code (0: none; :data:`FAULT_CHECKS` names it) and stores the offending
value and the limit at ``state[FAULT_VALUE]``, ``state[FAULT_LIMIT]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from puncture_rt.core.compile import jit
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import SupervisorLimits
from puncture_rt.hal.base import Measurement, Status
from puncture_rt.core.compile.jit import FloatBuf


@dataclass(frozen=True, slots=True)
class Fault:
    """Why the supervisor stopped the run."""

    check: str
    value: float
    limit: float
    t_ns: int
    seq: int

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form (NaN becomes the string "nan")."""
        return {
            "check": self.check,
            "value": self.value if math.isfinite(self.value) else str(self.value),
            "limit": self.limit,
            "t_ns": self.t_ns,
            "seq": self.seq,
        }


def blackbox_range(seq: int, samples: int) -> dict[str, int]:
    """The seq range of the last ``samples`` samples up to the fault at ``seq`` (the black box)."""
    return {"first_seq": max(0, seq - samples), "last_seq": seq, "samples": min(seq, samples) + 1}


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
_WINDOW = 14          # the success-rate window, 1.0 per late tick: slots _WINDOW .. _WINDOW + n − 1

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
_PR_SIZE = 10

# --- fault codes ---------------------------------------------------------------------------
FAULT_NONE = 0
FAULT_MISSED_DEADLINES = 1
FAULT_SUCCESS_RATE = 2
FAULT_COMMAND_NONFINITE = 3
FAULT_HAL_READ_ERROR = 4
FAULT_FORCE_NAN = 5
FAULT_POSITION_NAN = 6
FAULT_POSITION_INVALID = 7
FAULT_FORCE_OUT_OF_RANGE = 8
FAULT_FORCE_LIMIT = 9
FAULT_POSITION_ENVELOPE = 10
FAULT_FORCE_STUCK = 11
FAULT_POSITION_STUCK = 12
#: not raised by these kernels: the loop body trips it on a failed HAL write
FAULT_HAL_WRITE_ERROR = 13
#: The check name (:attr:`Fault.check`) by fault code.
FAULT_CHECKS: tuple[str, ...] = (
    "", "watchdog_missed_deadlines", "watchdog_success_rate", "command_nonfinite", "hal_read_error",
    "force_nan", "position_nan", "position_invalid", "force_out_of_range", "force_limit",
    "position_envelope", "force_stuck", "position_stuck", "hal_write_error",
)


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
        #: the limits (``_U_MIN`` ...); constant for the run
        self.params: FloatBuf = jit.floats(pr)
        #: the per-tick state; rewritten in place, never replaced (the compiled block holds it)
        self.state: FloatBuf = jit.zeros(_WINDOW + limits.success_window)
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
        st[_WINDOW:] = jit.zeros(n)  # in place: same length, same container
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

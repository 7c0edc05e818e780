"""The safety supervisor: per-tick input checks, output limits, deadline watchdogs.

Every limit comes from the run's ``[supervisor]`` table or the rig file (amplifier
range). A tripped check returns a :class:`Fault` naming the check, the value and the
limit; the body then puts the output in the safe state and the run stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import SupervisorLimits
from puncture_rt.hal.base import Measurement, Status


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


class Supervisor:
    """Checks run in a fixed order every tick; the first failing one trips.

    Parameters
    ----------
    limits
        The run's supervisor limits.
    rig
        Gives the amplifier output range (voltage limits).
    dt_s
        Control period, s (for the slew limit per tick).
    """

    __slots__ = ("lim", "u_min", "u_max", "du_max", "_last_u", "_last_f", "_last_x", "_same_f",
                 "_same_x", "_missed_run", "_window", "_wi", "_late_in_window", "limited_count", "_seq0")

    def __init__(self, limits: SupervisorLimits, rig: RigConfig, dt_s: float) -> None:
        self.lim = limits
        self.u_min = rig.amplifier.out_min_V
        self.u_max = rig.amplifier.out_max_V
        self.du_max = limits.slew_max_V_per_s * dt_s
        self._last_u = limits.safe_voltage_V
        self._last_f = math.nan
        self._last_x = math.nan
        self._same_f = 0
        self._same_x = 0
        self._missed_run = 0
        self._window = bytearray(limits.success_window)
        self._wi = 0
        self._late_in_window = 0
        self.limited_count = 0
        self._seq0 = -1

    def reset_output(self, u_V: float) -> None:
        """Tell the slew limiter what the output currently is."""
        self._last_u = u_V

    def on_activate(self, u_V: float) -> None:
        """Lifecycle hook (ARM, START, RECOVER): start the checks afresh from output ``u_V``, V.

        The slew limiter starts from ``u_V``; the deadline watchdogs (consecutive misses,
        the success-rate window) and the stuck-sensor counters forget the previous run.
        The limits and ``limited_count`` (a run total) are kept.
        """
        self.reset_output(u_V)
        self._last_f = math.nan
        self._last_x = math.nan
        self._same_f = 0
        self._same_x = 0
        self._missed_run = 0
        self._window[:] = bytes(len(self._window))
        self._wi = 0
        self._late_in_window = 0
        self._seq0 = -1

    def check_timing(self, missed: int, seq: int, t_ns: int) -> Fault | None:
        """Deadline watchdogs: N consecutive missed ticks, and the on-time rate in a window."""
        late = 1 if missed > 0 else 0
        self._missed_run = self._missed_run + missed if late else 0
        w = self._window
        self._late_in_window += late - w[self._wi]
        w[self._wi] = late
        self._wi = (self._wi + 1) % len(w)
        if self._missed_run >= self.lim.missed_deadlines_max:
            return Fault("watchdog_missed_deadlines", float(self._missed_run),
                         float(self.lim.missed_deadlines_max), t_ns, seq)
        if self._seq0 < 0:
            self._seq0 = seq
        if seq - self._seq0 >= len(w):
            ok = 1.0 - self._late_in_window / len(w)
            if ok < self.lim.success_min:
                return Fault("watchdog_success_rate", ok, self.lim.success_min, t_ns, seq)
        return None

    def check_inputs(self, m: Measurement, status: Status, seq: int) -> Fault | None:
        """Sensor validity, force limit and position envelope."""
        t = m.t_ns
        if status is not Status.OK:
            return Fault("hal_read_error", float(status), 0.0, t, seq)
        f = m.f_uN
        x = m.x_um
        if f != f:
            return Fault("force_nan", f, 0.0, t, seq)
        if x != x:
            return Fault("position_nan", x, 0.0, t, seq)
        if not m.x_valid:
            return Fault("position_invalid", x, 0.0, t, seq)
        if not m.f_valid:
            return Fault("force_out_of_range", f, 0.0, t, seq)
        lim = self.lim
        if abs(f) > lim.force_max_uN:
            return Fault("force_limit", f, lim.force_max_uN, t, seq)
        if x < lim.position_min_um:
            return Fault("position_envelope", x, lim.position_min_um, t, seq)
        if x > lim.position_max_um:
            return Fault("position_envelope", x, lim.position_max_um, t, seq)
        n = lim.stuck_samples
        if n:
            self._same_f = self._same_f + 1 if f == self._last_f else 0
            self._same_x = self._same_x + 1 if x == self._last_x else 0
            self._last_f = f
            self._last_x = x
            if self._same_f >= n:
                return Fault("force_stuck", float(self._same_f), float(n), t, seq)
            if self._same_x >= n:
                return Fault("position_stuck", float(self._same_x), float(n), t, seq)
        return None

    def limit(self, u_V: float) -> tuple[float, bool]:
        """Apply the voltage range and slew limit; return (u, limited)."""
        u = u_V
        if u != u:  # NaN command: hold the last output
            u = self._last_u
        lo = self._last_u - self.du_max
        hi = self._last_u + self.du_max
        if u < lo:
            u = lo
        elif u > hi:
            u = hi
        if u < self.u_min:
            u = self.u_min
        elif u > self.u_max:
            u = self.u_max
        self._last_u = u
        limited = u != u_V
        if limited:
            self.limited_count += 1
        return u, limited

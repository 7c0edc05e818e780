"""The fixed-rate clock: absolute deadlines t0 + k·Δt, hybrid sleep/spin wait, overrun policy.

Deadline k is ``t0 + k·period``. Before each tick the clock sleeps (``time.sleep``)
until ``busy_wait_ns`` before the deadline and then spins on ``time.monotonic_ns``.
A tick that starts at ``now`` has lateness ``now − deadline``.

Overrun policies (:class:`~puncture_rt.config.run.OverrunPolicy`):

``skip``
    Keep phase. When a tick wakes one or more whole periods late, the passed deadlines
    are skipped and counted (``missed``); the tick runs as the latest passed deadline, so
    every executed tick has ``0 ≤ lateness < period`` (plus wait jitter).
``catch_up``
    Every deadline gets a tick; late ticks run back to back until the loop is on time
    again. A backlog of more than ``max_backlog`` periods is skipped (and counted).
``hardware_paced``
    ``pace()`` (the DAQ's ``wait_sample``) blocks until the next sample clock edge instead
    of the software wait. The hardware clock is the time base: ``pace_missed()`` (the
    backend's ``missed_clocks``) says how many edges passed unserved, and those become
    missed periods (skipped deadlines, seen by the deadline watchdog); a failed wait counts
    as one. Lateness is measured against the edge grid anchored on the first wake and
    re-anchored on the earliest wake (a wake before its estimated edge moves the grid;
    every 1024 ticks the grid moves by the window's minimum lateness), so the host/DAQ
    clock drift does not accumulate. The tick's time is the sample's time on the DAQ clock,
    ``k·period`` since the first edge, so a run lasts a whole number of hardware periods.

Slack: with an ``idle`` function (``run`` passes ``LoopBody.idle``: the HAL's
``DaqBackend.idle``, where the simulated DAQ draws its next noise block ahead, and that
block's switch), the clock calls ``idle(deadline)`` after each tick, when the next
deadline (or, hardware-paced, the next edge's estimate) is still ahead, before it sleeps
or spins; the time spent there is counted (``idle_*`` in the summary), and so are the
calls that returned after the deadline.

Time source: the host's ``time.monotonic_ns`` and ``time.sleep`` by default; a
:class:`TimeSource` passed in (``time_source``) replaces both, so the clock runs on a fake
clock in tests (it sleeps for nothing) or on another monotonic base.

Also here: :class:`TimingStats` (lateness percentiles) and :class:`PartTimer` (cheap
per-part ``perf_counter_ns`` stamps around read, control, write and hand-off).
"""

from __future__ import annotations

import time
from array import array
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Protocol

import numpy as np

from puncture_rt.config.run import OverrunPolicy
from puncture_rt.hal.base import Measurement, Status
from puncture_rt.hal.rig import Rig
from puncture_rt.run.clocks.rt_setup import RealtimeSetup, spin_budget_ns

#: tick(seq, k, t_ns, lateness_ns, missed) -> keep going
TickFn = Callable[[int, int, int, int, int], bool]


class TimeSource(Protocol):
    """Where the fixed-rate clock reads the time and sleeps (default: ``time.monotonic_ns``, ``time.sleep``)."""

    def now_ns(self) -> int:
        """A monotonic time, ns."""
        ...

    def sleep_s(self, duration_s: float) -> None:
        """Sleep about ``duration_s`` (may return early or late, as ``time.sleep``), s."""
        ...


def spin_ns(duration_ns: int) -> None:
    """Busy-wait ``duration_ns`` (used by the ``late_tick`` fault), ns."""
    end = time.perf_counter_ns() + duration_ns
    while time.perf_counter_ns() < end:
        pass


class TimingStats:
    """Lateness of the executed ticks (the last ``capacity`` kept) and skip bookkeeping.

    Parameters
    ----------
    capacity
        Ticks kept for percentiles (preallocated; older ticks are overwritten).
    """

    __slots__ = ("lateness", "capacity", "n", "max_ns", "missed", "late_ticks", "pace_errors", "skips", "_skips_max",
                 "idle_calls", "idle_ns", "idle_max_ns", "idle_late")

    def __init__(self, capacity: int) -> None:
        self.capacity = max(int(capacity), 1)
        self.lateness = array("q", bytes(8 * self.capacity))
        self.n = 0
        self.max_ns = 0
        self.missed = 0
        self.late_ticks = 0
        self.pace_errors = 0
        self.skips: list[tuple[int, int]] = []
        self._skips_max = 100_000
        self.idle_calls = 0    # idle() calls in the slack
        self.idle_ns = 0       # time spent in them, ns
        self.idle_max_ns = 0
        self.idle_late = 0     # calls that returned after the deadline they were given

    def add_idle(self, dt_ns: int, late: bool) -> None:
        """Record one ``idle()`` call that took ``dt_ns`` (``late``: it returned past its deadline)."""
        self.idle_calls += 1
        self.idle_ns += dt_ns
        if dt_ns > self.idle_max_ns:
            self.idle_max_ns = dt_ns
        if late:
            self.idle_late += 1

    def add_skip(self, k: int, n: int) -> None:
        """Record that deadlines k..k+n−1 were skipped."""
        self.missed += n
        if len(self.skips) < self._skips_max:
            self.skips.append((k, n))

    def missed_in(self, k0: int, k1: int) -> int:
        """Skipped deadlines with index in [k0, k1)."""
        return sum(max(0, min(k + n, k1) - max(k, k0)) for k, n in self.skips)

    def summary(self) -> dict[str, Any]:
        """Lateness percentiles p50/p99/p99.9 and max (µs), ticks, missed periods, late ticks, the slack's idle calls."""
        n = min(self.n, self.capacity)
        out: dict[str, Any] = {"ticks": self.n, "missed_periods": self.missed, "late_ticks": self.late_ticks,
                               "pace_errors": self.pace_errors, "lateness_max_us": self.max_ns / 1e3,
                               "idle_calls": self.idle_calls, "idle_total_ms": self.idle_ns / 1e6,
                               "idle_max_us": self.idle_max_ns / 1e3, "idle_late_calls": self.idle_late}
        if n:
            a = np.frombuffer(self.lateness, dtype=np.int64, count=n)
            p = np.percentile(a, [50.0, 99.0, 99.9])
            out.update({"lateness_p50_us": float(p[0]) / 1e3, "lateness_p99_us": float(p[1]) / 1e3,
                        "lateness_p999_us": float(p[2]) / 1e3, "lateness_mean_us": float(a.mean()) / 1e3,
                        "percentile_ticks": n})
        return out


class FixedRateClock:
    """Run a tick function at absolute deadlines.

    Parameters
    ----------
    period_ns
        Δt, ns.
    policy
        Overrun policy.
    busy_wait_ns
        Spin this long before each deadline instead of sleeping, ns.
    stats_capacity
        Ticks kept for lateness percentiles.
    pace
        For ``hardware_paced``: blocks until the next hardware sample (``Rig.wait_sample``).
    pace_missed
        For ``hardware_paced``: clocks missed before the edge the last ``pace()`` returned on
        (``DaqBackend.missed_clocks``); None: the backend reports none.
    max_backlog
        ``catch_up`` skips a backlog longer than this many periods.
    idle
        Background work for the slack (``DaqBackend.idle``): called with the next
        deadline (``time.monotonic_ns()`` time) when it is still ahead; None: none.
    time_source
        Where the time is read and the wait sleeps (None: ``time.monotonic_ns`` and
        ``time.sleep``, looked up at :meth:`run`).
    """

    # (9 parameters: the clock's policy, its wait, and the three hooks a backend and a test inject)
    def __init__(self, period_ns: int, *, policy: OverrunPolicy = OverrunPolicy.SKIP, busy_wait_ns: int = 150_000,
                 stats_capacity: int = 1 << 20, pace: Callable[[], Status] | None = None,
                 max_backlog: int = 1000, pace_missed: Callable[[], int] | None = None,
                 idle: Callable[[int], None] | None = None, time_source: TimeSource | None = None) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be positive, got {period_ns}")
        if policy is OverrunPolicy.HARDWARE_PACED and pace is None:
            raise ValueError("hardware_paced needs a pace() function")
        self.period_ns = int(period_ns)
        self.policy = OverrunPolicy(policy)
        self.busy_wait_ns = int(busy_wait_ns)
        self.pace = pace
        self.pace_missed = pace_missed
        self.max_backlog = int(max_backlog)
        self.idle = idle
        self.time_source = time_source
        self.stats = TimingStats(stats_capacity)
        self.t0_ns = 0
        self.ticks = 0

    # (over 80 lines: the loop is one frame on purpose, its state in locals, no call per tick but the tick)
    def run(self, tick: TickFn, *, start_delay_ns: int = 1_000_000, max_ticks: int | None = None) -> None:
        """Tick until ``tick`` returns False (or ``max_ticks`` ticks ran).

        Parameters
        ----------
        tick
            ``tick(seq, k, t_ns, lateness_ns, missed)``: seq is the executed-tick index
            (contiguous), k the deadline index, t_ns the actual start time since t0 (ns;
            ``hardware_paced``: the edge's time ``k·period``),
            missed the deadlines skipped just before this tick.
        start_delay_ns
            t0 is this long after the call, ns.
        max_ticks
            Stop after this many ticks.
        """
        src = self.time_source
        mono: Callable[[], int] = time.monotonic_ns if src is None else src.now_ns
        sleep: Callable[[float], None] = time.sleep if src is None else src.sleep_s
        period = self.period_ns
        busy = self.busy_wait_ns
        st = self.stats
        lat_arr = st.lateness
        cap = st.capacity
        skip = self.policy is OverrunPolicy.SKIP
        paced = self.policy is OverrunPolicy.HARDWARE_PACED
        pace = self.pace
        pace_missed = self.pace_missed
        idle = self.idle
        win_min = 1 << 62
        win_n = 0
        backlog = self.max_backlog
        limit = max_ticks if max_ticks is not None else (1 << 62)
        t0 = mono() + start_delay_ns
        self.t0_ns = t0
        k = 0
        seq = 0
        while seq < limit:
            if paced:
                if idle is not None and seq:
                    edge = t0 + k * period  # the next edge's estimate on the grid
                    t_i = mono()
                    if t_i < edge:
                        idle(edge)
                        t_e = mono()
                        st.add_idle(t_e - t_i, t_e > edge)
                ok = pace() is Status.OK  # type: ignore[misc]
                now = mono()
                missed = pace_missed() if pace_missed is not None else 0
                if not ok:
                    st.pace_errors += 1
                    if missed < 1:
                        missed = 1  # no clock came on time
                if seq == 0:
                    t0 = now
                    self.t0_ns = now
                if missed:
                    st.late_ticks += 1
                    st.add_skip(k, missed)
                    k += missed
                late = now - (t0 + k * period)
                if late < 0:  # woke before the estimated edge: the grid was late, move it
                    t0 += late
                    late = 0
                if late < win_min:
                    win_min = late
                win_n += 1
                if win_n == 1024:  # drift the other way: move the grid by the window's minimum
                    t0 += win_min
                    win_min = 1 << 62
                    win_n = 0
                t_tick = k * period  # the sample's time on the DAQ clock
            else:
                deadline = t0 + k * period
                now = mono()
                if idle is not None and now < deadline:  # the slack: after the tick's work, before the wait
                    idle(deadline)
                    t_e = mono()
                    st.add_idle(t_e - now, t_e > deadline)  # in the slack: the call costs no tick time
                    now = t_e
                rem = deadline - now
                if rem > busy:
                    sleep((rem - busy) * 1e-9)
                    now = mono()
                while now < deadline:
                    now = mono()
                late = now - deadline
                missed = 0
                if late >= period:
                    st.late_ticks += 1
                    if skip or late >= backlog * period:
                        missed = late // period
                        st.add_skip(k, missed)
                        k += missed
                        late -= missed * period
                t_tick = now - t0
            if late > st.max_ns:
                st.max_ns = late
            lat_arr[st.n % cap] = late
            st.n += 1
            keep = tick(seq, k, t_tick, late, missed)
            seq += 1
            k += 1
            if not keep:
                break
        self.ticks = seq


_HIST_BINS = 2000  # 0.5 µs bins up to 1 ms; longer durations land in the last bin
_HIST_NS = 500


class PartTimer:
    """Accumulates last/mean/max and a histogram of named tick parts from ``perf_counter_ns`` stamps, ns.

    The histogram (preallocated, 0.5 µs bins up to 1 ms) gives the median and p99 without
    storing every duration: a host stall of 100 ms moves the mean but not the median.
    """

    __slots__ = ("names", "last", "total", "max", "count", "hist")

    def __init__(self, names: tuple[str, ...]) -> None:
        self.names = names
        self.last = [0] * len(names)
        self.total = [0] * len(names)
        self.max = [0] * len(names)
        self.count = [0] * len(names)
        self.hist = [[0] * _HIST_BINS for _ in names]

    def add(self, i: int, dt_ns: int) -> None:
        """Record one duration of part ``i``, ns."""
        self.last[i] = dt_ns
        self.total[i] += dt_ns
        self.count[i] += 1
        if dt_ns > self.max[i]:
            self.max[i] = dt_ns
        b = dt_ns // _HIST_NS
        self.hist[i][b if b < _HIST_BINS else _HIST_BINS - 1] += 1

    def _quantile_us(self, i: int, q: float) -> float:
        target = q * self.count[i]
        acc = 0
        for b, n in enumerate(self.hist[i]):
            acc += n
            if acc >= target:
                return (b + 0.5) * _HIST_NS / 1e3  # bin centre
        return self.max[i] / 1e3

    def summary(self) -> dict[str, dict[str, float]]:
        """{part: {last_us, mean_us, median_us, p99_us, max_us, count}} (median/p99 to ±0.25 µs)."""
        out: dict[str, dict[str, float]] = {}
        for i, name in enumerate(self.names):
            c = self.count[i]
            out[name] = {"last_us": self.last[i] / 1e3, "mean_us": (self.total[i] / c / 1e3) if c else 0.0,
                         "median_us": self._quantile_us(i, 0.5) if c else 0.0,
                         "p99_us": self._quantile_us(i, 0.99) if c else 0.0,
                         "max_us": self.max[i] / 1e3, "count": c}
        return out


PART_NAMES = ("read", "control", "write", "handoff", "tick")
_READ, _CONTROL, _WRITE, _HANDOFF, _TICK = range(5)


class TimedRig:
    """Proxy in front of a rig that stamps read and write times into a :class:`PartTimer`.

    ``control`` is the time from the end of the read to the start of the write (faults,
    supervisor, references, controller, limits).
    """

    __slots__ = ("_rig", "_timer", "_clock", "t_read_end", "t_start")

    def __init__(self, rig: Rig, timer: PartTimer) -> None:
        self._rig = rig
        self._timer = timer
        self._clock = time.perf_counter_ns
        self.t_read_end = 0
        self.t_start = 0

    @property
    def applied_u_V(self) -> float:
        """The wrapped rig's last applied voltage, V."""
        return float(self._rig.applied_u_V)

    @property
    def inner(self) -> Rig:
        """The wrapped rig (the body's one-call tick updates it directly)."""
        return self._rig

    def read(self, t_ns: int, m: Measurement) -> Status:
        """Timed ``Rig.read``; the caller sets :attr:`t_start` (perf_counter_ns) at the tick start."""
        st = self._rig.read(t_ns, m)
        t = self._clock()
        self._timer.add(_READ, t - self.t_start)
        self.t_read_end = t
        return st

    def write(self, u_V: float) -> Status:
        """Timed ``Rig.write`` (the control part ends where the first write of the tick starts)."""
        t = self._clock()
        st = self._rig.write(u_V)
        t2 = self._clock()
        if self.t_read_end:
            self._timer.add(_CONTROL, t - self.t_read_end)
            self.t_read_end = 0
        self._timer.add(_WRITE, t2 - t)
        return st

    def open(self) -> None:
        """``Rig.open`` (not timed)."""
        self._rig.open()

    def close(self) -> None:
        """``Rig.close`` (not timed)."""
        self._rig.close()

    def activate(self, safe_u_V: float) -> Status:
        """``Rig.activate`` (not timed)."""
        return self._rig.activate(safe_u_V)

    def deactivate(self, safe_u_V: float) -> Status:
        """``Rig.deactivate`` (not timed)."""
        return self._rig.deactivate(safe_u_V)


class TimedSink:
    """Proxy in front of a sink that times the sample hand-off (``emit``)."""

    __slots__ = ("_sink", "_timer", "_clock", "emit_end")

    def __init__(self, sink: Any, timer: PartTimer) -> None:
        self._sink = sink
        self._timer = timer
        self._clock = time.perf_counter_ns
        self.emit_end = 0

    def emit_row(self, raw: memoryview) -> None:
        """Timed emit of a kernel-filled record (its bytes)."""
        t = self._clock()
        self._sink.emit_row(raw)
        t2 = self._clock()
        self._timer.add(_HANDOFF, t2 - t)
        self.emit_end = t2

    def event(self, t_ns: int, seq: int, kind: str, detail: dict[str, object]) -> None:
        """Forward an event (not timed)."""
        self._sink.event(t_ns, seq, kind, detail)


@contextmanager
def realtime_section(clock: FixedRateClock, setup: RealtimeSetup | None) -> Iterator[None]:
    """Hold the real-time setup for one clock run, and undo it afterwards, even on error.

    With SCHED_FIFO granted under RT throttling, the busy-wait is capped (see
    :func:`~puncture_rt.run.clocks.rt_setup.spin_budget_ns`).
    """
    try:
        if setup is not None:
            setup.apply()
            clock.busy_wait_ns = spin_budget_ns(clock.busy_wait_ns, clock.period_ns, setup.ok("sched_fifo"))
        yield
    finally:
        if setup is not None:
            setup.undo()

"""A fake monotonic clock for the fixed-rate clock's tests: no test sleeps for real."""

from __future__ import annotations


class FakeTime:
    """A :class:`~puncture_rt.run.clocks.fixed_rate.TimeSource` whose time moves only when read, slept or advanced.

    Parameters
    ----------
    read_ns
        What one reading costs, ns: the clock's spin moves on by it (so a spin ends).
    start_ns
        The time of the first reading, ns.
    """

    def __init__(self, read_ns: int = 1_000, start_ns: int = 10**12) -> None:
        self.t_ns = start_ns
        self.read_ns = read_ns
        self.reads = 0
        self.slept_s = 0.0

    def now_ns(self) -> int:
        self.reads += 1
        self.t_ns += self.read_ns
        return self.t_ns

    def sleep_s(self, duration_s: float) -> None:
        self.slept_s += duration_s
        self.t_ns += max(0, round(duration_s * 1e9))

    def advance(self, duration_ns: int) -> None:
        """A tick (or the host) takes ``duration_ns``."""
        self.t_ns += duration_ns

"""A test-only DAQ backend that corrupts what a simulated DAQ reads and writes (the rig's own error paths).

The run's fault injection is the tick's (``blocks.faults``); this wrapper exercises the
:class:`~puncture_rt.hal.rig.Rig` below it: a failed read, an alarm, NaN volts, a failed write.
"""

from __future__ import annotations

import math

from puncture_rt.hal.base import AnalogIn, DaqBackend, Status
from puncture_rt.hal.sim import SimDaq


class FaultyDaq(DaqBackend):
    """``inner`` with one corruption switched on at a time (``kind``: None, ``read_error``,
    ``position_invalid``, ``force_nan``, ``force_offset`` (``value``: DAQ V), ``write_error``)."""

    def __init__(self, inner: SimDaq) -> None:
        self.inner = inner
        self.kind: str | None = None
        self.value = 0.0

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def read(self, t_ns: int, out: AnalogIn) -> Status:
        st = self.inner.read(t_ns, out)
        if self.kind == "read_error":
            return Status.ERROR
        if self.kind == "position_invalid":
            out.position_V = self.inner.rig.position_sensor.invalid_V
            out.position_alarm = True
        elif self.kind == "force_nan":
            out.force_V = math.nan
        elif self.kind == "force_offset":
            out.force_V += self.value
        return st

    def write(self, volts: float) -> Status:
        if self.kind == "write_error":
            return Status.ERROR
        return self.inner.write(volts)

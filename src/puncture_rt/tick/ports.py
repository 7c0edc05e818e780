"""What the tick needs of the rig and of the sink: the body's ports, as Protocols."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from puncture_rt.hal.base import Measurement, Status
from puncture_rt.hal.rig import Rig

__all__ = ["RigPort", "RowSink", "Sink"]


class RigPort(Protocol):
    """What the body needs of a rig (:class:`puncture_rt.hal.rig.Rig`, or a timing proxy in front of one)."""

    @property
    def applied_u_V(self) -> float:
        """The piezo voltage the last successful write commanded, V."""
        ...

    @property
    def inner(self) -> Rig:
        """The rig itself: the one-call tick reads its containers and updates it directly."""
        ...

    def open(self) -> None: ...
    def close(self) -> None: ...
    def activate(self, safe_u_V: float) -> Status: ...
    def deactivate(self, safe_u_V: float) -> Status: ...
    def read(self, t_ns: int, m: Measurement) -> Status: ...
    def write(self, u_V: float) -> Status: ...


class Sink(Protocol):
    """Where the body hands samples (the bytes of one SAMPLE_DTYPE record) and events."""

    def emit_row(self, raw: memoryview) -> None: ...
    def event(self, t_ns: int, seq: int, kind: str, detail: dict[str, object]) -> None: ...


class RowSink(Sink, Protocol):
    """A sink whose buffer the block kernel writes rows into (:class:`~puncture_rt.run.sinks.BlockSink`)."""

    def rows(self) -> tuple[np.ndarray, int]: ...
    def advance(self, k: int) -> None: ...

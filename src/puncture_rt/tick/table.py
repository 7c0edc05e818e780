"""The tick table: where a body's containers sit in its arena, the time of START and the sample's bytes.

:func:`~puncture_rt.tick.kernel.sim_tick` takes the arena and this one int64 table
instead of nineteen containers (each argument of a call from Python costs about 0.1 µs):
the offsets table (``C_*``: start, length), the time of START (``T_RUN0``) and the bytes
of one sample record (``T_REC``), which the kernel writes and the sink copies.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from puncture_rt.core.compile import jit
from puncture_rt.core.compile.jit import FloatBuf
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.hal.base import NoiseBlocks
from puncture_rt.tick.kernel import C_NOISE_F, C_NOISE_X, T_REC, T_RUN0, T_SIZE


class TickTable:
    """The int64 table of one body's compiled tick (offsets, START time, the sample record).

    Attributes
    ----------
    offs
        The table itself (``C_*`` pairs, ``T_RUN0``, ``T_REC``), never replaced.
    rec
        The sample record's bytes as a one-row SAMPLE_DTYPE array (a view into :attr:`offs`).
    raw
        The same bytes as a memoryview: what the sinks copy (no buffer export per tick).
    placed
        Every container is in the arena: the one-call tick can run.
    """

    __slots__ = ("offs", "rec", "raw", "placed", "_noise_offs")

    def __init__(self) -> None:
        self.offs = np.full(T_SIZE, -1, dtype=np.int64)
        self.offs[T_RUN0] = 0
        raw = self.offs[T_REC:].view(np.uint8)[:SAMPLE_DTYPE.itemsize]
        self.rec: Any = raw.view(SAMPLE_DTYPE)
        self.raw: memoryview = raw.data
        self.placed = False
        self._noise_offs: dict[int, int] = {}  # id → arena offset of the DAQ's four noise containers

    def set_run0(self, t_ns: int) -> None:
        """The time of START, ns (the kernel's t_run = t − START)."""
        self.offs[T_RUN0] = t_ns

    def place(self, arena: jit.Arena | None, parts: dict[int, FloatBuf], noise: NoiseBlocks | None) -> bool:
        """Fill the offsets of ``parts`` (``C_*`` → container) and of the noise pairs; whether all are in ``arena``."""
        self.placed = False
        if arena is None or noise is None:
            return False
        offs = self.offs
        for c, buf in parts.items():
            o = arena.offset(buf)
            if o < 0:
                return False
            offs[2 * c] = o
            offs[2 * c + 1] = len(buf)
        # the DAQ's two noise pairs change places at every refill: where each one starts
        noise_offs = {id(buf): arena.offset(buf) for buf in noise.pairs}
        if min(noise_offs.values()) < 0:
            return False
        self._noise_offs = noise_offs
        self.placed = True
        self.sync_noise(noise)
        return True

    def sync_noise(self, noise: NoiseBlocks) -> None:
        """Point the noise entries at the current pair (it moves at every refill): two stores."""
        f, x = noise.current
        offs = self.offs
        offs[2 * C_NOISE_F] = self._noise_offs[id(f)]
        offs[2 * C_NOISE_F + 1] = len(f)
        offs[2 * C_NOISE_X] = self._noise_offs[id(x)]
        offs[2 * C_NOISE_X + 1] = len(x)

"""Sinks the loop body emits into: a block buffer (lockstep) that hands numpy blocks on."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from puncture_rt.core.sample import SAMPLE_DTYPE

BlockFn = Callable[[np.ndarray], None]
EventFn = Callable[[int, int, str, dict[str, object]], None]


class BlockSink:
    """Buffers samples in a preallocated structured array and flushes full blocks.

    Parameters
    ----------
    on_block
        Called with a copy of each full (or final partial) block of SAMPLE_DTYPE records.
    on_event
        Called with (t_ns, seq, kind, detail) for every event, in order with the
        samples (pending samples are flushed first).
    block
        Records per block.
    copy
        Hand on copies (the consumer keeps the blocks); False lends the buffer itself,
        valid until ``on_block`` returns (a recorder that only writes it out).
    """

    __slots__ = ("_buf", "_raw", "_size", "_copy", "_n", "_on_block", "_on_event", "count")

    def __init__(self, on_block: BlockFn, on_event: EventFn, *, block: int = 4096, copy: bool = True) -> None:
        self._copy = copy
        self._buf = np.zeros(block, dtype=SAMPLE_DTYPE)
        self._raw = self._buf.view(np.uint8)
        self._size = SAMPLE_DTYPE.itemsize
        self._n = 0
        self._on_block = on_block
        self._on_event = on_event
        self.count = 0

    def emit(self, rec: tuple[int | float, ...]) -> None:
        """Store one sample."""
        n = self._n
        self._buf[n] = rec
        n += 1
        self.count += 1
        if n == len(self._buf):
            self._on_block(self._buf.copy() if self._copy else self._buf)
            n = 0
        self._n = n

    def emit_row(self, raw: memoryview) -> None:
        """Store the sample whose bytes are ``raw`` (one SAMPLE_DTYPE record written by a kernel)."""
        n = self._n
        size = self._size
        self._raw[n * size:(n + 1) * size] = raw
        n += 1
        self.count += 1
        if n == len(self._buf):
            self._on_block(self._buf.copy() if self._copy else self._buf)
            n = 0
        self._n = n

    def event(self, t_ns: int, seq: int, kind: str, detail: dict[str, object]) -> None:
        """Forward an event."""
        self._on_event(t_ns, seq, kind, detail)

    def rows(self) -> tuple[np.ndarray, int]:
        """The buffer and its first free row, for a kernel that writes samples in place."""
        return self._buf, self._n

    def advance(self, k: int) -> None:
        """``k`` rows from the first free one were written in place; hand the block on when full."""
        n = self._n + k
        self.count += k
        if n >= len(self._buf):
            self._on_block(self._buf.copy() if self._copy else self._buf)
            n = 0
        self._n = n

    def flush(self) -> None:
        """Hand on the partial block."""
        if self._n:
            self._on_block(self._buf[: self._n].copy() if self._copy else self._buf[: self._n])
            self._n = 0

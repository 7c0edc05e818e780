"""The recorder's chunk indexes, kept compact: one row of integers a chunk, records only at close.

An hour at 10 kHz writes thousands of chunks. One ``mcap.records.ChunkIndex`` object a
chunk (with its dict of message-index offsets) grew the I/O process by about 1 KiB a
chunk, 5.7 MiB in the hour's soak (docs/reliability.md); a row here is 72 bytes, and the
MCAP ChunkIndex records are built from the rows when the summary section is written.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

#: the row's columns: the ChunkIndex fields, and the message index offsets of channels 1 and 2 (0: none)
_COLUMNS = ("start_time", "end_time", "chunk_offset", "chunk_length", "index_length", "compressed", "uncompressed",
            "index_offset_1", "index_offset_2")
_INITIAL_ROWS = 256


class ChunkIndexes:
    """The chunk indexes of a recording so far (channels 1 and 2 only), as integer rows.

    Parameters
    ----------
    compression
        The recording's chunk compression name (the same for every chunk).
    """

    def __init__(self, compression: str) -> None:
        self.compression = compression
        self._rows = np.zeros((_INITIAL_ROWS, len(_COLUMNS)), dtype=np.uint64)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    # the ChunkIndex record's own fields, by keyword: a bundle of them would only be unpacked here
    def add(self, *, start_time: int, end_time: int, chunk_offset: int, chunk_length: int,
            index_offsets: dict[int, int], index_length: int, compressed: int, uncompressed: int) -> None:
        """One chunk's index: log times (ns), its offset and length, its message indexes' offsets, bytes."""
        if self._n == len(self._rows):  # doubling: amortised O(1), a few KiB an hour
            self._rows = np.concatenate([self._rows, np.zeros_like(self._rows)])
        self._rows[self._n] = (start_time, end_time, chunk_offset, chunk_length, index_length, compressed,
                               uncompressed, index_offsets.get(1, 0), index_offsets.get(2, 0))
        self._n += 1

    def records(self) -> Iterator[Any]:
        """The ``mcap.records.ChunkIndex`` records, in file order (built one at a time)."""
        from mcap.records import ChunkIndex

        for row in self._rows[:self._n].tolist():
            start, end, offset, length, index_length, compressed, uncompressed, off1, off2 = row
            offsets = {ch: off for ch, off in ((1, off1), (2, off2)) if off}
            yield ChunkIndex(message_start_time=start, message_end_time=end, chunk_start_offset=offset,
                             chunk_length=length, message_index_offsets=offsets, message_index_length=index_length,
                             compression=self.compression, compressed_size=compressed,
                             uncompressed_size=uncompressed)

"""Decode one recorded or published sample message (test-only: readers decode whole blocks with numpy)."""

from __future__ import annotations

import numpy as np

from puncture_rt.core.sample import SAMPLE_DTYPE


def decode_cdr(data: bytes | memoryview) -> tuple[np.void, str]:
    """One CDR ``Sample`` message → (record, phase name)."""
    size = SAMPLE_DTYPE.itemsize
    body = memoryview(data)[4:]
    rec = np.frombuffer(body[:size], dtype=SAMPLE_DTYPE)[0]
    n = int.from_bytes(body[size:size + 4], "little")
    name = bytes(body[size + 4:size + 4 + n - 1]).decode()
    return rec, name

"""The recorder's compact chunk indexes: the same ChunkIndex records, a row of integers a chunk."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.recording.chunk_index import ChunkIndexes
from puncture_rt.recording.writer import McapRecorder


def test_rows_become_the_chunk_index_records_past_the_first_allocation() -> None:
    idx = ChunkIndexes("zstd")
    n = 1000  # past the initial 256 rows: the table grows
    for i in range(n):
        idx.add(start_time=10 * i, end_time=10 * i + 9, chunk_offset=100 + i, chunk_length=50, index_length=7,
                index_offsets={1: 150 + i} if i % 3 else {1: 150 + i, 2: 160 + i}, compressed=40, uncompressed=80)
    recs = list(idx.records())
    assert len(idx) == len(recs) == n
    r = recs[3]
    assert (r.message_start_time, r.message_end_time, r.chunk_start_offset, r.chunk_length) == (30, 39, 103, 50)
    assert r.message_index_offsets == {1: 153, 2: 163} and recs[4].message_index_offsets == {1: 154}
    assert (r.compression, r.compressed_size, r.uncompressed_size, r.message_index_length) == ("zstd", 40, 80, 7)


def test_many_chunks_are_indexed_and_found_by_a_reader(tmp_path: Path) -> None:
    path = tmp_path / "many.mcap"
    rec = np.zeros(50_000, dtype=SAMPLE_DTYPE)
    rec["seq"] = np.arange(len(rec))
    rec["t_ns"] = rec["seq"] * 100_000
    w = McapRecorder(path, t0_ns=1, chunk_size=4096)  # small chunks: hundreds of them
    w.write_samples(rec, ["p"])
    w.write_event(0, 0, "note", {})
    w.close()
    chunks = len(w._chunk_indexes)
    assert chunks > 256
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and len(summary.chunk_indexes) == chunks
        assert sum(1 for _ in make_reader(f).iter_messages()) == len(rec) + 1

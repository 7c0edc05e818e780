"""MCAP recording: round trip, independent decoding, index, compression, truncation."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from puncture_rt.core.errors import RecordingError
from puncture_rt.recording.reader import read_recording
from puncture_rt.core.sample import FIELD_NAMES, HIDDEN_FIELDS, SAMPLE_DTYPE, SCHEMA_VERSION
from puncture_rt.recording.schema import ROS2MSG, SCHEMA_NAME, decode_event_cdr
from puncture_rt.recording.writer import EVENT_TOPIC, SAMPLE_TOPIC, McapRecorder

T0_NS = 1_765_000_000_000_000_000
PHASES = ["approach", "puncture", "retract"]


def make_samples(n: int, seed: int = 0) -> np.ndarray:
    """n synthetic 10 kHz samples in three phases, random floats in every float field."""
    rng = np.random.default_rng(seed)
    r = np.zeros(n, dtype=SAMPLE_DTYPE)
    r["seq"] = np.arange(n, dtype=np.uint64)
    r["t_ns"] = np.arange(n, dtype=np.int64) * 100_000
    r["lateness_ns"] = rng.integers(0, 5000, n)
    r["t_s"] = r["t_ns"] * 1e-9
    for name in FIELD_NAMES:
        if SAMPLE_DTYPE[name] == np.dtype("<f8") and name != "t_s":
            r[name] = rng.normal(0.0, 100.0, n)
    r["phase"] = np.minimum(np.arange(n) * 3 // max(n, 1), 2)
    r["state"] = 2
    r["flags"] = rng.integers(0, 32, n)
    return r


def write(path: Path, samples: np.ndarray, *, block: int = 1000, **kw: object) -> None:
    rec = McapRecorder(path, t0_ns=T0_NS, **kw)  # type: ignore[arg-type]
    rec.write_run_metadata({"run": {"controller": "aretdic"}}, PHASES, {"command": "test"})
    rec.write_event(0, 0, "transition", {"from": "armed", "to": "running"})
    for a in range(0, len(samples), block):
        rec.write_samples(samples[a:a + block], PHASES)
    rec.write_event(int(samples["t_ns"][-1]), int(samples["seq"][-1]), "transition", {"to": "finished"})
    rec.close({"ok": True, "samples": len(samples)})


def test_round_trip_bit_equal(tmp_path: Path) -> None:
    s = make_samples(12_345)
    p = tmp_path / "run.mcap"
    write(p, s, block=777, chunk_size=64 * 1024)
    r = read_recording(p)
    assert not r.truncated and r.warning is None
    assert np.array_equal(r.samples["seq"], np.arange(len(s)))
    assert r.samples.tobytes() == s.tobytes()  # bit-equal, NaN-safe
    assert r.phase_names == PHASES
    assert [e["kind"] for e in r.events] == ["transition", "transition"]
    assert r.events[1]["detail"] == {"to": "finished"}
    assert r.metadata["run"]["phase_names"] == PHASES
    assert r.metadata["run"]["config"]["run"]["controller"] == "aretdic"
    assert r.metadata["run"]["start_time_ns"] == T0_NS
    assert r.metadata["summary"] == {"ok": True, "samples": len(s)}


def test_nan_and_phase_alternation_round_trip(tmp_path: Path) -> None:
    s = make_samples(500)
    s["phase"] = np.arange(500) % 3  # worst case: every message changes phase
    s["f_un"][::7] = np.nan
    p = tmp_path / "alt.mcap"
    write(p, s, block=64, chunk_size=4096)
    r = read_recording(p)
    assert r.samples.tobytes() == s.tobytes()


def _independent_cdr(data: bytes, msgdef: str) -> dict[str, object]:
    """A tiny CDR (little-endian) parser driven only by the ROS 2 .msg text."""
    fmt = {"uint64": "Q", "int64": "q", "float64": "d", "uint8": "B", "uint32": "I", "int32": "i"}
    assert data[:4] == b"\x00\x01\x00\x00"
    body, off, out = data[4:], 0, {}
    for line in msgdef.strip().splitlines():
        code = line.split("#", 1)[0].split()
        if not code:
            continue  # a comment line
        typ, name = code
        if typ == "string":
            off = (off + 3) // 4 * 4
            (n,) = struct.unpack_from("<I", body, off)
            out[name] = body[off + 4:off + 4 + n - 1].decode()
            assert body[off + 4 + n - 1] == 0
            off += 4 + n
        else:
            size = struct.calcsize("<" + fmt[typ])
            off = (off + size - 1) // size * size
            (out[name],) = struct.unpack_from("<" + fmt[typ], body, off)
            off += size
    assert off == len(body)
    return out


def test_decodable_without_project_code(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    s = make_samples(3000)
    p = tmp_path / "ind.mcap"
    write(p, s)
    with open(p, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schema = next(sc for sc in summary.schemas.values() if sc.name == SCHEMA_NAME)
        assert schema.encoding == "ros2msg"
        msgs = [(ch, m) for _, ch, m in reader.iter_messages(topics=[SAMPLE_TOPIC])]
    ch, m = msgs[2100]
    assert ch.message_encoding == "cdr"
    got = _independent_cdr(m.data, schema.data.decode())
    want = s[2100]
    for name in FIELD_NAMES:
        if name in HIDDEN_FIELDS:  # the padding byte is CDR's alignment, not a field of the .msg
            assert name not in got
        else:
            assert got[name] == want[name].item(), name
    assert got["phase_name"] == PHASES[int(want["phase"])]
    assert m.log_time == m.publish_time == T0_NS + int(want["t_ns"])
    assert m.sequence == int(want["seq"])
    assert schema.data.decode() == ROS2MSG


def test_mcap_index_and_summary(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    s = make_samples(20_000)
    p = tmp_path / "idx.mcap"
    write(p, s, chunk_size=128 * 1024)
    with open(p, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {SAMPLE_TOPIC, EVENT_TOPIC}
        assert topics[EVENT_TOPIC].message_encoding == "cdr"
        assert all("offered_qos_profiles" in c.metadata for c in topics.values())
        assert summary.statistics.channel_message_counts[topics[SAMPLE_TOPIC].id] == len(s)
        assert summary.statistics.message_count == len(s) + 2
        assert len(summary.chunk_indexes) > 3
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
        seqs = [m.sequence for _, _, m in reader.iter_messages(topics=[SAMPLE_TOPIC])]
        assert seqs == list(range(len(s)))
        events = [decode_event_cdr(m.data) for _, _, m in reader.iter_messages(topics=[EVENT_TOPIC])]
        assert events[0][2] == "transition" and json.loads(events[0][3]) == {"from": "armed", "to": "running"}
        names = {md.name for md in reader.iter_metadata()}
        assert names == {"run", "summary"}
        assert reader.get_header().profile == "ros2"


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_compression_applies(tmp_path: Path, compression: str) -> None:
    from mcap.reader import make_reader

    if compression == "lz4":
        pytest.importorskip("lz4.frame")
    s = make_samples(5000)
    p = tmp_path / f"{compression}.mcap"
    write(p, s, compression=compression, chunk_size=64 * 1024)
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    want = "" if compression == "none" else compression
    assert {ci.compression for ci in summary.chunk_indexes} == {want}
    assert read_recording(p).samples.tobytes() == s.tobytes()


def test_stream_reader_validates_crcs(tmp_path: Path) -> None:
    from mcap.stream_reader import StreamReader

    p = tmp_path / "crc.mcap"
    write(p, make_samples(4000), chunk_size=32 * 1024)
    with open(p, "rb") as f:
        n = sum(1 for _ in StreamReader(f, validate_crcs=True).records)
    assert n > 4000


def test_truncated_file_reads_prefix(tmp_path: Path) -> None:
    s = make_samples(30_000)
    p = tmp_path / "full.mcap"
    write(p, s, chunk_size=256 * 1024)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    r = read_recording(cut)
    assert r.truncated
    assert r.warning and "summary" in r.warning and "bytes after the last complete record" in r.warning
    n = len(r.samples)
    assert 0.3 * len(s) < n < 0.65 * len(s)
    assert r.samples.tobytes() == s[:n].tobytes()  # an exact prefix
    assert r.phase_names[: int(r.samples["phase"].max()) + 1] == PHASES[: int(r.samples["phase"].max()) + 1]
    assert "run" in r.metadata and "summary" not in r.metadata


def test_killed_writer_without_close(tmp_path: Path) -> None:
    s = make_samples(5000)
    p = tmp_path / "abort.mcap"
    rec = McapRecorder(p, t0_ns=T0_NS, chunk_size=16 * 1024)
    rec.write_run_metadata({}, PHASES, {})
    rec.write_samples(s, PHASES)
    rec.abort()
    r = read_recording(p)
    assert r.truncated and r.samples.tobytes() == s.tobytes()


def test_not_mcap_and_missing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_text("not an mcap file")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_recording(bad)
    with pytest.raises(RecordingError, match="no such file"):
        read_recording(tmp_path / "missing.mcap")


def test_bad_phase_index_rejected(tmp_path: Path) -> None:
    s = make_samples(10)
    s["phase"][3] = 9
    rec = McapRecorder(tmp_path / "x.mcap", t0_ns=T0_NS)
    with pytest.raises(RecordingError, match="phase index 9"):
        rec.write_samples(s, PHASES)
    rec.close()


def test_version_1_file_is_read_with_current_names(tmp_path: Path) -> None:
    from _legacy import V1_ROS2MSG, write_v1

    s = make_samples(2000)
    ev = {"t_ns": 0, "seq": 0, "kind": "transition", "detail": {"from": "armed", "to": "running"}}
    p = write_v1(tmp_path / "v1.mcap", s, PHASES, [ev], {"run": {"controller": "tdic"}})
    assert "f_uN" in V1_ROS2MSG
    r = read_recording(p)
    assert r.schema_version == 1
    assert r.samples.tobytes() == s.tobytes()
    assert np.array_equal(r.samples["f_un"], s["f_un"]) and np.array_equal(r.samples["h_hat"], s["h_hat"])
    assert r.events == [ev]


def test_version_2_file_replays_as_the_current_one(tmp_path: Path) -> None:
    """A file of version 2 (pad in the .msg, int64 event seq) reads to the same samples and events."""
    from _legacy import V2_EVENT_ROS2MSG, V2_ROS2MSG, write_v2

    s = make_samples(3000)
    evs = [{"t_ns": 0, "seq": 0, "kind": "transition", "detail": {"from": "armed", "to": "running"}},
           {"t_ns": 10**8, "seq": 1000, "kind": "fault", "detail": {"check": "force_limit", "value": 2.0}}]
    old = write_v2(tmp_path / "v2.mcap", s, PHASES, evs, {"run": {"controller": "tdic"}})
    assert "uint8 pad" in V2_ROS2MSG and "int64 seq" in V2_EVENT_ROS2MSG
    new = tmp_path / "v3.mcap"
    rec = McapRecorder(new, t0_ns=T0_NS)
    rec.write_run_metadata({"run": {"controller": "tdic"}}, PHASES, {})
    for ev in evs:
        rec.write_event(ev["t_ns"], ev["seq"], ev["kind"], ev["detail"])
    rec.write_samples(s, PHASES)
    rec.close()
    a, b = read_recording(old), read_recording(new)
    assert (a.schema_version, b.schema_version) == (2, SCHEMA_VERSION)
    assert a.samples.tobytes() == b.samples.tobytes() == s.tobytes()
    assert a.events == b.events == evs and a.phase_names == b.phase_names == PHASES


def test_one_seq_type_and_no_pad_field_in_the_recorded_schemas() -> None:
    from puncture_rt.recording.schema import EVENT_ROS2MSG

    assert "uint64 seq" in ROS2MSG and "uint64 seq" in EVENT_ROS2MSG and "int64 seq" not in EVENT_ROS2MSG.replace(
        "uint64 seq", "")
    assert " pad " not in ROS2MSG and "pad" not in [line.split()[1] for line in ROS2MSG.splitlines()[1:]]


def test_event_seq_above_int64_round_trips(tmp_path: Path) -> None:
    p = tmp_path / "big.mcap"
    rec = McapRecorder(p, t0_ns=T0_NS)
    rec.write_run_metadata({}, PHASES, {})
    rec.write_event(5, 2**63 + 7, "transition", {})
    rec.close()
    assert read_recording(p).events[0]["seq"] == 2**63 + 7


def test_current_file_carries_schema_version(tmp_path: Path) -> None:
    p = tmp_path / "v3.mcap"
    write(p, make_samples(100))
    r = read_recording(p)
    assert r.schema_version == SCHEMA_VERSION == 3
    assert r.metadata["run"]["schema_version"] == SCHEMA_VERSION
    assert r.events[0] == {"t_ns": 0, "seq": 0, "kind": "transition", "detail": {"from": "armed", "to": "running"}}


def test_unknown_sample_schema_is_refused(tmp_path: Path) -> None:
    from mcap.writer import Writer

    p = tmp_path / "other.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(SCHEMA_NAME, "ros2msg", b"float64 something_else\n")
        cid = w.register_channel(SAMPLE_TOPIC, "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00" + bytes(8), 1)
        w.finish()
    with pytest.raises(RecordingError, match="unknown sample fields"):
        read_recording(p)


def test_read_reports_progress_up_to_the_file_size(tmp_path: Path) -> None:
    p = tmp_path / "prog.mcap"
    write(p, make_samples(20_000), chunk_size=64 * 1024)
    seen: list[tuple[int, int]] = []
    read_recording(p, progress=lambda done, total: seen.append((done, total)))
    size = p.stat().st_size
    assert len(seen) > 3 and all(t == size for _, t in seen)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen) and size * 0.8 < seen[-1][0] <= size


# ---------------------------------------------------------------- the chunk builder (recording/chunk.py)
def _file_order(path: Path) -> list[tuple[int, int, int, bytes]]:
    """Every message as (channel_id, log_time, sequence, data), in the order the file holds them."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(m.channel_id, m.log_time, m.sequence, m.data)
                for _, _, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.mark.parametrize("block", [1, 20, 333])
def test_messages_equal_the_per_message_serializer(tmp_path: Path, block: int) -> None:
    """Each sample message is byte for byte schema.encode_cdr's, events sit where they were written."""
    from mcap.reader import make_reader

    from puncture_rt.recording.schema import encode_cdr, encode_event_cdr

    s = make_samples(3000, seed=block)
    s["phase"] = (np.arange(3000) // 250) % 3  # runs of equal phase, three name lengths
    p = tmp_path / "order.mcap"
    rec = McapRecorder(p, t0_ns=T0_NS, chunk_size=8 * 1024)
    want: list[tuple[int, int, int, bytes]] = []
    cdr = encode_cdr(s, PHASES)
    n_events = 0
    for k, a in enumerate(range(0, len(s), block)):
        rec.write_samples(s[a:a + block], PHASES)
        want += [(1, T0_NS + int(s["t_ns"][i]), int(s["seq"][i]), cdr[i]) for i in range(a, min(a + block, len(s)))]
        if k % 5 == 2:  # an event between two blocks, at the time of the block's last sample
            t, q = int(s["t_ns"][want[-1][2]]), want[-1][2]
            rec.write_event(t, q, "overrun", {"k": k})
            # the event's MCAP sequence is its number in the file; the tick q is in the message
            want.append((2, T0_NS + t, n_events,
                         encode_event_cdr(t, q, "overrun", json.dumps({"k": k}, separators=(",", ":")))))
            n_events += 1
    rec.close()
    assert _file_order(p) == want
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 10


def test_chunks_close_at_the_message_that_reaches_chunk_size(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    s = make_samples(4000)
    p = tmp_path / "chunks.mcap"
    write(p, s, block=97, chunk_size=16 * 1024)
    with open(p, "rb") as f:
        cis = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    biggest = 4 + SAMPLE_DTYPE.itemsize + 4 + max(len(n) for n in PHASES) + 1 + 31
    assert all(16 * 1024 <= ci.uncompressed_size < 16 * 1024 + biggest for ci in cis[:-1])
    assert cis[-1].uncompressed_size < 16 * 1024 + biggest


def test_time_range_read_and_message_indexes(tmp_path: Path) -> None:
    """A time-range read returns exactly that range; every MessageIndex entry points at its message."""
    import zstandard
    from mcap.reader import make_reader
    from mcap.records import Chunk, MessageIndex
    from mcap.stream_reader import StreamReader

    s = make_samples(20_000)
    p = tmp_path / "range.mcap"
    write(p, s, block=20, chunk_size=64 * 1024)
    lo, hi = T0_NS + int(s["t_ns"][7_321]), T0_NS + int(s["t_ns"][12_345])
    with open(p, "rb") as f:
        got = [m.sequence for _, _, m in make_reader(f).iter_messages(topics=[SAMPLE_TOPIC], starting_at=lo,
                                                                        ending_before=hi)]
    assert got == list(range(7_321, 12_345))
    entries = {1: 0, 2: 0}
    with open(p, "rb") as f:
        records = list(StreamReader(f, emit_chunks=True).records)
    for rec in records:
        if isinstance(rec, Chunk):
            raw = zstandard.ZstdDecompressor().decompress(rec.data, max_output_size=rec.uncompressed_size)
        elif isinstance(rec, MessageIndex):
            for log_time, offset in rec.records:
                opcode, _, channel, _, t = struct.unpack_from("<BQHIQ", raw, offset)
                assert (opcode, channel, t) == (0x05, rec.channel_id, log_time)
                entries[rec.channel_id] += 1
    assert entries == {1: len(s), 2: 2}


def test_block_is_copied_and_names_may_change(tmp_path: Path) -> None:
    """The caller may reuse its block at once; a new list of names applies from that block on."""
    s = make_samples(600)
    s["phase"] = 0
    keep = s.copy()
    p = tmp_path / "reuse.mcap"
    rec = McapRecorder(p, t0_ns=T0_NS)
    rec.write_samples(s[:300], ["first"])
    s["f_un"][:300] = -1.0  # the caller overwrites its buffer before the chunk is written
    rec.write_samples(s[300:], ["renamed"])
    rec.close()
    from _cdr import decode_cdr

    msgs = [m for m in _file_order(p) if m[0] == 1]
    assert [decode_cdr(d)[1] for *_, d in msgs] == ["first"] * 300 + ["renamed"] * 300
    assert np.array_equal(np.array([decode_cdr(d)[0]["f_un"] for *_, d in msgs]),
                          np.concatenate([keep["f_un"][:300], s["f_un"][300:]]))


def test_wrong_dtype_rejected(tmp_path: Path) -> None:
    rec = McapRecorder(tmp_path / "d.mcap", t0_ns=T0_NS)
    with pytest.raises(RecordingError, match="expected SAMPLE_DTYPE"):
        rec.write_samples(np.zeros(3, dtype=[("seq", "<u8")]), PHASES)
    rec.close()


def test_event_sequence_numbers_are_unique_within_the_channel(tmp_path: Path) -> None:
    """MCAP wants ``sequence`` unique per channel: events sharing a tick (a fault, its transition,
    the phase it ended) get 0, 1, 2, ... in file order; the tick index stays in the message."""
    from mcap.reader import make_reader

    path = tmp_path / "ev.mcap"
    ticks = [0, 0, 0, 13403, 13403, 20000]
    with McapRecorder(path, t0_ns=0) as w:
        w.write_samples(make_samples(100), PHASES)
        for i, tick in enumerate(ticks):
            w.write_event(tick * 100_000, tick, "transition", {"i": i})
    with open(path, "rb") as f:
        msgs = [m for _, _, m in make_reader(f).iter_messages(topics=[EVENT_TOPIC], log_time_order=False)]
    assert [m.sequence for m in msgs] == list(range(len(ticks)))
    assert [decode_event_cdr(m.data)[1] for m in msgs] == ticks
    assert [e["seq"] for e in read_recording(path).events] == ticks


# --- recording off the tick's thread (recording/background.py) ------------------------------

def test_a_background_recording_holds_what_a_direct_one_holds(tmp_path: Path) -> None:
    """simulate records through the writer thread; the file has every sample and event, in order."""
    from puncture_rt.config.loading import resolve
    from puncture_rt.recording.reader import read_recording
    from puncture_rt.run.clocks.lockstep import simulate

    cfg = resolve(None, overrides=["telemetry.enabled=false", "recording.chunk_size_bytes=65536"])
    res = simulate(cfg, duration_s=0.5, out_path=tmp_path / "a.mcap")
    rec = read_recording(tmp_path / "a.mcap")
    assert not rec.truncated
    assert rec.samples.tobytes() == res.samples.tobytes()
    assert [(e["t_ns"], e["seq"], e["kind"]) for e in rec.events] == \
        [(e["t_ns"], e["seq"], e["kind"]) for e in res.events]
    assert rec.metadata["summary"]["samples_recorded"] == len(res.samples)


def test_a_writer_thread_failure_reaches_the_caller(tmp_path: Path) -> None:
    """A write that fails on the writer thread is raised at the next call, and the file is aborted."""
    from puncture_rt.core.errors import RecordingError
    from puncture_rt.core.sample import SAMPLE_DTYPE
    from puncture_rt.recording.background import BackgroundRecorder
    from puncture_rt.recording.writer import McapRecorder

    inner = McapRecorder(tmp_path / "b.mcap", t0_ns=0)
    bg = BackgroundRecorder(inner)
    recs = np.zeros(3, dtype=SAMPLE_DTYPE)
    recs["phase"] = 7  # no such phase: write_samples fails in the writer thread
    bg.write_samples(recs, ["only"])
    with pytest.raises(RecordingError, match="phase index 7"):
        bg.close({})
    assert inner._closed  # aborted, not left open

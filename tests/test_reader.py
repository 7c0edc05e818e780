"""The reader reads around damage, as `mcap recover` does, and every replay command says so.

Each test damages a recording the way the issue-10 probe did (a broken zstd frame, a
zeroed CRC with flipped data, a wrong schema on our topic, garbage metadata, a bad
record header) and checks that the good chunks are read, the bad ones reported, and
that no replay command prints a traceback.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.recording.reader import read_recording
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.recording.writer import McapRecorder

runner = CliRunner()
PHASES = ["approach", "track"]
CONFIG = {"run_source": "<embedded>", "rig_source": "<embedded>",
          "run": {"controller": "aretdic", "scenario": {"name": "cosine"}}, "rig": {"name": "sim", "backend": "sim"}}
N = 6000


def _samples(n: int = N) -> np.ndarray:
    r = np.zeros(n, dtype=SAMPLE_DTYPE)
    r["seq"] = np.arange(n)
    r["t_ns"] = np.arange(n) * 100_000
    r["t_s"] = r["t_ns"] * 1e-9
    r["f_ref_un"] = 250 - 250 * np.cos(np.pi * r["t_s"])
    r["f_un"] = r["f_ref_un"] + 0.5
    r["x_ref_um"] = 50.0
    r["x_um"] = 50.1
    r["state"] = 2
    r["flags"] = 3
    r["phase"] = (np.arange(n) >= n // 2).astype(np.uint8)
    return r


def _record(path: Path, compression: str = "zstd") -> Path:
    rec = McapRecorder(path, t0_ns=1_765_000_000_000_000_000, chunk_size=64 * 1024, compression=compression)
    rec.write_run_metadata(CONFIG, PHASES, {})
    rec.write_event(0, 0, "transition", {"to": "running"})
    rec.write_samples(_samples(), PHASES)
    rec.close({"ok": True})
    return path


def _chunks(data: bytes) -> list[int]:
    """Offsets of the top-level Chunk records."""
    pos, out = 8, []
    while pos < len(data):
        op, ln = struct.unpack_from("<BQ", data, pos)
        if op == 0x02:
            break
        if op == 0x06:
            out.append(pos)
        pos += 9 + ln
    return out


def _replay_all(path: Path, tmp_path: Path) -> list[tuple[str, int, str]]:
    """Run every offline replay command on ``path``: (command, exit code, output)."""
    out = []
    for cmd in (["info"], ["metrics"], ["info", "--json"], ["export", "--csv", str(tmp_path / "o.csv"), "--force"],
                ["plot", "--out", str(tmp_path / "o.png"), "--force"]):
        res = runner.invoke(app, ["replay", cmd[0], str(path), *cmd[1:]])
        assert "Traceback" not in res.output, res.output
        assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
        out.append((cmd[0], res.exit_code, res.output))
    return out


def test_sound_file_has_no_problems(tmp_path: Path) -> None:
    rec = read_recording(_record(tmp_path / "ok.mcap"))
    assert len(rec.samples) == N and rec.problems == [] and rec.warning is None


def test_broken_zstd_frame_skips_one_chunk_and_reads_the_rest(tmp_path: Path) -> None:
    p = _record(tmp_path / "r.mcap")
    b = bytearray(p.read_bytes())
    chunks = _chunks(bytes(b))
    assert len(chunks) >= 4
    at = chunks[1]
    # the chunk's fields (times, size, CRC, "zstd", records length), then the frame: break its
    # header and first block (the magic kept), which fails at any level (a fast level stores
    # literals raw, so damage further in may decode to wrong bytes and fail the CRC instead)
    frame = at + 9 + 8 + 8 + 8 + 4 + 4 + len(b"zstd") + 8
    assert b[frame:frame + 4] == b"\x28\xb5\x2f\xfd"
    b[frame + 4:frame + 34] = b"\xff" * 30
    p.write_bytes(bytes(b))
    rec = read_recording(p)
    assert [pr.kind for pr in rec.problems] == ["chunk"]
    assert rec.problems[0].offset == at and "decompress" in rec.problems[0].reason
    assert 0 < len(rec.samples) < N
    assert rec.warning is not None and f"1 of {len(chunks)} chunks" in rec.warning
    for cmd, code, output in _replay_all(p, tmp_path):
        assert code == 0, (cmd, output)
        assert "damaged" in output, (cmd, output)


def test_crc_mismatch_skips_the_chunk(tmp_path: Path) -> None:
    p = _record(tmp_path / "r.mcap", compression="none")
    b = bytearray(p.read_bytes())
    at = _chunks(bytes(b))[2]
    b[at + 9 + 500] ^= 0x01
    p.write_bytes(bytes(b))
    rec = read_recording(p)
    assert [pr.reason for pr in rec.problems] == ["CRC mismatch (data corrupt); skipped"]
    assert 0 < len(rec.samples) < N


def test_zeroed_crc_with_flipped_data_drops_the_implausible_samples(tmp_path: Path) -> None:
    p = _record(tmp_path / "r.mcap", compression="none")
    b = bytearray(p.read_bytes())
    s = _samples()
    k = 1234
    at = bytes(b).index(s[k].tobytes())
    chunk = max(c for c in _chunks(bytes(b)) if c < at)
    b[chunk + 9 + 24:chunk + 9 + 28] = b"\x00\x00\x00\x00"  # CRC 0: "not computed"
    f_off = SAMPLE_DTYPE.fields["f_un"][1]  # type: ignore[index]
    b[at + f_off + 7] = 0x7F  # the exponent's high bits set: ~250 µN becomes ~1e305
    p.write_bytes(bytes(b))
    rec = read_recording(p)
    assert [pr.kind for pr in rec.problems] == ["samples"] and rec.problems[0].samples_lost == 1
    assert len(rec.samples) == N - 1 and k not in rec.samples["seq"]
    assert rec.warning is not None and "implausible" in rec.warning
    res = runner.invoke(app, ["replay", "metrics", str(p), "--json"])
    assert res.exit_code == 0
    m = json.loads(res.stdout)
    assert math.isfinite(m["overall"]["force"]["rmse_uN"])


def test_invalid_record_header_resyncs_to_the_next_chunk(tmp_path: Path) -> None:
    p = _record(tmp_path / "r.mcap")
    b = bytearray(p.read_bytes())
    at = _chunks(bytes(b))[1]
    b[at] = 0x42  # not an MCAP opcode
    p.write_bytes(bytes(b))
    rec = read_recording(p)
    assert [pr.kind for pr in rec.problems] == ["record"] and "0x42" in rec.problems[0].reason
    assert 0 < len(rec.samples) < N
    assert rec.samples["seq"][-1] == N - 1  # the chunks after the damage were read


def test_bad_record_length_in_a_complete_file_is_damage_not_truncation(tmp_path: Path) -> None:
    p = _record(tmp_path / "r.mcap")
    b = bytearray(p.read_bytes())
    at = _chunks(bytes(b))[1]
    b[at + 1:at + 9] = struct.pack("<Q", 1 << 62)
    p.write_bytes(bytes(b))
    rec = read_recording(p)
    assert rec.problems and rec.samples["seq"][-1] == N - 1


def test_channel_with_our_topic_and_another_schema_is_skipped(tmp_path: Path) -> None:
    from mcap.writer import Writer

    p = tmp_path / "foreign.mcap"
    with p.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("other/Thing", "jsonschema", b"{}")
        cid = w.register_channel("/puncture/sample", "json", sid)
        for i in range(20):
            w.add_message(cid, i, b'{"a": 1}', i)
        w.finish()
    rec = read_recording(p)
    assert len(rec.samples) == 0
    assert any(pr.kind == "channel" and "other/Thing" in pr.reason for pr in rec.problems)
    assert rec.foreign is not None and "other/Thing" in rec.foreign
    # info describes it and warns; every other replay command refuses it: exit 2, one line, nothing written
    for cmd, code, output in _replay_all(p, tmp_path):
        if cmd == "info":
            assert code == 0 and "not a puncture-rt recording" in output, (cmd, output)
        else:
            assert code == 2 and len(output.strip().splitlines()) == 1, (cmd, output)
            assert "not a puncture-rt recording" in output, (cmd, output)
    assert not (tmp_path / "o.csv").exists() and not (tmp_path / "o.png").exists()


@pytest.mark.parametrize("config", ['"garbage"', '{"run": 5, "rig": "x"}', "[1, 2]", "{{{"])
def test_garbage_metadata_is_ignored_with_a_warning(tmp_path: Path, config: str) -> None:
    from mcap.writer import Writer

    p = tmp_path / "meta.mcap"
    rec_ok = read_recording(_record(tmp_path / "ok.mcap"))
    from puncture_rt.recording.layout import SAMPLE_TOPIC
    from puncture_rt.recording.schema import ROS2MSG, SCHEMA_NAME

    with p.open("wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        # a puncture-rt sample channel (without samples, unchunked: written at once), so that the file is ours
        w.register_channel(SAMPLE_TOPIC, "cdr", w.register_schema(SCHEMA_NAME, "ros2msg", ROS2MSG.encode()))
        w.add_metadata("run", {"config": config, "phase_names": '[1, {"a": 2}]'})
        w.finish()
    rec = read_recording(p)
    if config != '"garbage"' and config != "{{{":
        assert any(pr.kind == "metadata" for pr in rec.problems)
    assert "phase_names" not in rec.metadata.get("run", {})
    assert rec_ok.metadata["run"]["phase_names"] == PHASES
    for cmd, code, output in _replay_all(p, tmp_path):
        assert code == 0, (cmd, output)


def test_not_mcap_and_directory_are_one_line_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world, not a recording")
    for target in (junk, tmp_path):
        res = runner.invoke(app, ["replay", "info", str(target)])
        assert res.exit_code == 2, res.output
        assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1


def test_short_channel_record_inside_a_chunk_is_chunk_damage(tmp_path: Path) -> None:
    """A channel record cut short inside an uncompressed, CRC-less chunk: mcap's EndOfFile is caught."""
    from mcap.writer import CompressionType, Writer

    p = tmp_path / "short.mcap"
    with p.open("wb") as f:
        w = Writer(f, compression=CompressionType.NONE, enable_crcs=False)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/other", "json", sid)
        w.add_message(cid, 0, b"{}", 0)
        w.finish()
    b = bytearray(p.read_bytes())
    at = _chunks(bytes(b))[0]
    body = at + 9 + 32 + 0 + 8  # chunk fields, empty compression string, records length
    inner = body
    while b[inner] != 0x04:  # the channel record inside the chunk
        inner += 9 + struct.unpack_from("<Q", b, inner + 1)[0]
    struct.pack_into("<Q", b, inner + 1, 2)  # a channel record of 2 bytes: mcap raises EndOfFile
    p.write_bytes(bytes(b))
    rec = read_recording(p)
    assert any(pr.kind == "chunk" for pr in rec.problems), rec.problems

"""The zstd level of a recording (``[recording] zstd_level``) and the reused chunk layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config import resolve
from puncture_rt.config.run import ZSTD_LEVEL_DEFAULT, ZSTD_LEVEL_MAX, ZSTD_LEVEL_MIN, Recording
from puncture_rt.errors import ConfigError, RecordingError
from puncture_rt.recording.chunk import ChunkBuffer
from puncture_rt.recording.reader import read_recording
from puncture_rt.recording.schema import SAMPLE_DTYPE
from puncture_rt.recording.writer import McapRecorder
from test_recording import PHASES, T0_NS, make_samples, write

runner = CliRunner()


def _chunk_sizes(path: Path) -> tuple[int, int]:
    """(compressed, uncompressed) bytes of every chunk of ``path``, summed."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    return (sum(ci.compressed_size for ci in summary.chunk_indexes),
            sum(ci.uncompressed_size for ci in summary.chunk_indexes))


def test_default_level_is_the_configs() -> None:
    """One default: the recorder's and the run file's are the same constant."""
    assert Recording().zstd_level == ZSTD_LEVEL_DEFAULT
    assert resolve(None).run.recording.zstd_level == ZSTD_LEVEL_DEFAULT


@pytest.mark.parametrize("level", [ZSTD_LEVEL_MIN, -7, -3, 1, 19])
def test_every_level_decodes_to_the_same_samples(tmp_path: Path, level: int) -> None:
    """The level changes the compressed size only: standard zstd frames, the same records."""
    s = make_samples(6000)
    ref, p = tmp_path / "ref.mcap", tmp_path / f"level{level}.mcap"
    write(ref, s, chunk_size=64 * 1024, zstd_level=3)
    write(p, s, chunk_size=64 * 1024, zstd_level=level)
    assert read_recording(p).samples.tobytes() == s.tobytes()
    assert _chunk_sizes(p)[1] == _chunk_sizes(ref)[1]  # the same uncompressed chunks


def test_level_trades_size_for_speed(tmp_path: Path) -> None:
    """A fast negative level gives larger chunks than a slow one (the setting is applied)."""
    s = make_samples(6000)
    fast, slow = tmp_path / "fast.mcap", tmp_path / "slow.mcap"
    write(fast, s, zstd_level=-50)
    write(slow, s, zstd_level=19)
    assert _chunk_sizes(fast)[0] > 1.1 * _chunk_sizes(slow)[0]


@pytest.mark.parametrize("level", [ZSTD_LEVEL_MIN - 1, ZSTD_LEVEL_MAX + 1, 1.5, True, "3"])
def test_recorder_rejects_a_bad_level_before_creating_the_file(tmp_path: Path, level: object) -> None:
    p = tmp_path / "bad.mcap"
    with pytest.raises(RecordingError, match="zstd level"):
        McapRecorder(p, zstd_level=level)  # type: ignore[arg-type]
    assert not p.exists()


@pytest.mark.parametrize("value,rule", [("23", "less than or equal to 22"), ("-131073", "greater than or equal"),
                                        ("1.5", "integer"), ("true", "boolean"), ('"fast"', "string")])
def test_config_rejects_a_bad_level(value: str, rule: str) -> None:
    """A bad ``recording.zstd_level`` is a ConfigError naming the field (the CLI's exit 2)."""
    with pytest.raises(ConfigError) as info:
        resolve(None, overrides=[f"recording.zstd_level={value}"])
    assert info.value.field == "recording.zstd_level", str(info.value)
    assert rule in str(info.value), str(info.value)


def test_cli_bad_level_is_one_line_exit_2() -> None:
    res = runner.invoke(app, ["simulate", "--duration", "0.01", "--set", "recording.zstd_level=99"])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert "recording.zstd_level" in res.output


def test_simulate_and_run_record_at_the_configured_level(tmp_path: Path) -> None:
    """Both recording paths (lockstep in process, `run`'s I/O process) take the level from the config."""
    sizes: dict[tuple[str, int], int] = {}
    for cmd in ("simulate", "run"):
        for level in (-100, 19):
            out = tmp_path / f"{cmd}{level}.mcap"
            args = [cmd, "--duration", "0.2", "--out", str(out), "--set", f"recording.zstd_level={level}"]
            if cmd == "run":
                # a loaded test machine misses deadlines: the recording, not the timing, is tested
                args += ["--no-rt", "--set", "telemetry.enabled=false", "--set", "supervisor.missed_deadlines_max=1000000000",
                         "--set", "supervisor.success_min=0.0"]
            res = runner.invoke(app, args)
            assert res.exit_code == 0, res.output
            sizes[cmd, level] = _chunk_sizes(out)[0]
            assert read_recording(out).metadata["run"]["config"]["run"]["recording"]["zstd_level"] == level
    for cmd in ("simulate", "run"):
        assert sizes[cmd, -100] > 1.1 * sizes[cmd, 19], sizes


def _general_layout(buf: ChunkBuffer) -> tuple[bytes, bytes]:
    """The records and index of ``buf`` laid out by the general (run by run) path."""
    recs = np.frombuffer(b"".join(buf._blocks), dtype=SAMPLE_DTYPE)
    log_time = recs["t_ns"].astype("<u8") + np.uint64(T0_NS)
    seq32 = (recs["seq"] & np.uint64(0xFFFFFFFF)).astype("<u4")
    body, starts = buf._messages(recs, recs["phase"], seq32, log_time)
    index = np.empty((len(recs), 2), dtype="<u8")
    index[:, 0] = log_time
    index[:, 1] = starts
    return body.tobytes(), index.tobytes()


def test_one_phase_chunks_in_reused_buffers_equal_the_general_layout() -> None:
    """Chunk after chunk (smaller, larger, another phase, seq past 2**32), the reused buffers
    hold exactly the records and index the general path lays out."""
    s = make_samples(3000)
    s["phase"] = 0
    s["seq"] += np.uint64(2**32 - 1000)  # the MCAP sequence wraps inside the chunk
    buf = ChunkBuffer(128 * 1024, T0_NS)
    buf.set_names(PHASES)
    for a, b, phase in ((0, 100, 0), (100, 400, 0), (400, 450, 0), (450, 800, 2), (800, 1200, 2)):
        part = s[a:b].copy()
        part["phase"] = phase
        raw = part.tobytes()
        assert buf.add_samples(raw, buf.phases_of(raw)) == b - a
        want_body, want_index = _general_layout(buf)
        built = buf.build()
        assert built.data.tobytes() == want_body
        assert built.sample_index.tobytes() == want_index
        assert built.start_time == T0_NS + int(part["t_ns"][0]) and built.end_time == T0_NS + int(part["t_ns"][-1])
        buf.clear()


def test_files_of_many_chunk_sizes_round_trip(tmp_path: Path) -> None:
    """flush() between blocks gives chunks of every size; each reads back bit for bit."""
    s = make_samples(9000)
    p = tmp_path / "flushes.mcap"
    rec = McapRecorder(p, t0_ns=T0_NS, chunk_size=32 * 1024)
    rng = np.random.default_rng(1)
    a = 0
    while a < len(s):
        b = min(len(s), a + int(rng.integers(1, 700)))
        rec.write_samples(s[a:b], PHASES)
        if rng.random() < 0.3:
            rec.flush()
        a = b
    rec.close()
    assert read_recording(p).samples.tobytes() == s.tobytes()

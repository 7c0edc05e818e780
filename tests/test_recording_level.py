"""The zstd level of a recording (``[recording] zstd_level``): validated, applied on both paths, decodable."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config import resolve
from puncture_rt.config.run import ZSTD_LEVEL_DEFAULT, ZSTD_LEVEL_MAX, ZSTD_LEVEL_MIN, Recording
from puncture_rt.core.errors import ConfigError, RecordingError
from puncture_rt.recording.reader import read_recording
from puncture_rt.recording.writer import McapRecorder
from test_recording import make_samples, write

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
    ratios: dict[tuple[str, int], float] = {}  # compressed / uncompressed: runs differ in length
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
            compressed, uncompressed = _chunk_sizes(out)
            ratios[cmd, level] = compressed / uncompressed
            assert read_recording(out).metadata["run"]["config"]["run"]["recording"]["zstd_level"] == level
    for cmd in ("simulate", "run"):
        assert ratios[cmd, -100] > 1.1 * ratios[cmd, 19], ratios


@pytest.mark.parametrize("level", [-7, -3, -1, 1, 3, 19])
def test_zstd_parameters_are_the_levels_with_the_fast_hash_table_capped(level: int) -> None:
    """Every parameter is the level's; on the fast strategy (the default −3's) hash_log is at most
    ZSTD_FAST_HASH_LOG. Lift the cap and a full chunk compresses to exactly the plain level's bytes."""
    import zstandard

    from puncture_rt.recording import compression as writer_compression

    plain = zstandard.ZstdCompressionParameters.from_level(level, source_size=1 << 20)
    ours = writer_compression.zstd_parameters(zstandard, level, 1 << 20)
    names = ("strategy", "window_log", "chain_log", "search_log", "min_match", "target_length")
    assert [getattr(ours, k) for k in names] == [getattr(plain, k) for k in names]
    if plain.strategy == 1:
        assert ours.hash_log == min(plain.hash_log, writer_compression.ZSTD_FAST_HASH_LOG) < plain.hash_log
    else:
        assert ours.hash_log == plain.hash_log
    data = make_samples(8000).tobytes()[: 1 << 20]
    got = zstandard.ZstdCompressor(compression_params=ours).compress(data)
    assert zstandard.ZstdDecompressor().decompress(got) == data  # a standard frame, content size in its header
    lifted = zstandard.ZstdCompressionParameters.from_level(level, source_size=1 << 20, hash_log=plain.hash_log)
    assert zstandard.ZstdCompressor(compression_params=lifted).compress(data) == \
        zstandard.ZstdCompressor(level=level).compress(data)


def test_default_recording_uses_the_capped_hash_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The recorder compresses with zstd_parameters (the cap changes its chunks), and either way
    every reader gets the same records."""
    from puncture_rt.recording import compression as writer_compression

    s = make_samples(12000)
    capped, plain = tmp_path / "capped.mcap", tmp_path / "plain.mcap"
    write(capped, s)
    monkeypatch.setattr(writer_compression, "ZSTD_FAST_HASH_LOG", 99)
    write(plain, s)
    assert capped.read_bytes() != plain.read_bytes()
    assert _chunk_sizes(capped)[1] == _chunk_sizes(plain)[1]
    assert read_recording(capped).samples.tobytes() == read_recording(plain).samples.tobytes() == s.tobytes()

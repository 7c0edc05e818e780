"""Chunk compression of a recording: the zstd level and parameters, the compressor.

``[recording] compression`` (``zstd``, ``lz4``, ``none``) and ``zstd_level``; on zstd's fast
strategy the hash table is capped (:func:`zstd_parameters`, docs/recording.md,
"Compression parameters").
"""

from __future__ import annotations

import operator
from pathlib import Path
from typing import Any

from puncture_rt.config.run import ZSTD_LEVEL_MAX, ZSTD_LEVEL_MIN, Compression
from puncture_rt.core.errors import RecordingError


def zstd_level(path: Path, level: Any) -> int:
    """``level`` as a zstd level, or RecordingError naming it."""
    try:
        value = None if isinstance(level, bool) else operator.index(level)
    except TypeError:
        value = None
    if value is None or not ZSTD_LEVEL_MIN <= value <= ZSTD_LEVEL_MAX:
        raise RecordingError(path=path, reason=f"zstd level {level!r} is not an integer in "
                                               f"{ZSTD_LEVEL_MIN} … {ZSTD_LEVEL_MAX}")
    return value


#: the largest ``hash_log`` the recorder gives zstd's fast strategy (levels 2 and below); see
#: :func:`zstd_parameters`
ZSTD_FAST_HASH_LOG = 11


def zstd_parameters(zstandard: Any, level: int, chunk_size: int) -> Any:
    """The zstd compression parameters of ``level`` for chunks of ``chunk_size`` bytes.

    Those of the level (``ZstdCompressionParameters.from_level``), except that on zstd's
    fast strategy (every level ≤ 2, the default −3 among them) the hash table has at most
    2**:data:`ZSTD_FAST_HASH_LOG` entries (8 KiB, instead of the level's 2**13 to 2**16):
    on recorded samples that takes 4–8 % less zstd CPU (a third less at level 2) for
    files within 1 % of the size (docs/recording.md, "Compression parameters"). The
    frames are standard zstd frames, with the content size in their header, as with a
    plain level; with the cap lifted, a full chunk compresses to the plain level's bytes.
    """
    params = zstandard.ZstdCompressionParameters.from_level(level, source_size=chunk_size)
    if params.strategy == 1 and params.hash_log > ZSTD_FAST_HASH_LOG:  # ZSTD_fast
        params = zstandard.ZstdCompressionParameters.from_level(level, source_size=chunk_size,
                                                                 hash_log=ZSTD_FAST_HASH_LOG)
    return params


def compression_name(compression: Compression | str) -> str:
    """The MCAP name of a chunk compression (``""`` for none)."""
    value = Compression(compression)
    return "" if value is Compression.NONE else value.value


def make_compressor(path: Path, name: str, level: int, chunk_size: int) -> Any:
    """The chunk compressor of ``name`` (``zstd``, ``lz4``; ``""``: None), or RecordingError."""
    if name == "zstd":
        try:
            import zstandard
        except ImportError as exc:
            raise RecordingError(path=path, reason="zstd compression needs 'zstandard'") from exc
        # one compressor per file: its context (hash tables, window) is reused chunk after chunk
        params = zstd_parameters(zstandard, zstd_level(path, level), chunk_size)
        return zstandard.ZstdCompressor(compression_params=params).compress
    if name == "lz4":
        try:
            import lz4.frame
        except ImportError as exc:
            raise RecordingError(path=path, reason="lz4 compression needs 'pip install lz4'") from exc
        return lz4.frame.compress
    return None

#!/usr/bin/env python3
"""What recording costs per sample in the I/O process: MCAP with zstd (issue 9: ≤ 0.5 µs/sample).

The samples are real: one lockstep run of the paper's cosine scenario, tiled (seq and t_ns
continued) to ``--samples``. Two figures per block size, each the median of ``--repeat``:

* ``writer``: ``McapRecorder.write_samples`` on blocks of that size, then ``close`` (the
  summary, indexes and the last chunk), divided by the samples;
* ``io_path``: what the I/O process does per poll (``service/io_process.py``): read the block
  out of the shared-memory ring, write it, add it to the running metrics (and, at the end,
  the metrics result and ``close``). The ring is filled beforehand, untimed (that is the
  loop's side), and drained a block per poll.

Block sizes: the I/O process polls every 2 ms when fewer than 256 samples wait, so at
10 kHz it sees blocks of about 20; 256 and 2048 are a backlog. Compressions, in the same
invocation: ``zstd`` (the recorder's default level), ``zstd:LEVEL``, ``lz4`` and ``none``;
``zstd:LEVEL:plain`` is that level with zstd's own parameters for it, without the recorder's
cap on the fast strategy's hash table (``recording.compression.ZSTD_FAST_HASH_LOG``).

``--baseline REV`` also measures the recorder (with its chunk builder), the ring and the
metrics accumulator as they were at git revision ``REV`` (their files loaded beside the
current ones), interleaved with the current ones so that both see the same machine load,
gives the speed-up and says whether both wrote the same bytes (with ``zstd`` each uses its
own default level, so that is before/after of what a run records; compare ``zstd:1`` for
the same level) and, where the bytes differ, whether they hold the same records (every
chunk decompressed: ``same_records``; other zstd parameters compress the same records to
other bytes). Prints JSON (with the default level, the 1-min load average at start and
end, and ``jit``: whether the metrics' kernel ran ahead of time); ``--markdown`` also prints the README rows on stderr, with the baseline's figures
when ``--baseline`` is given.

    .venv/bin/python scripts/bench_recording.py --samples 30000 --repeat 3 --blocks 20 256 2048 --markdown
    .venv/bin/python scripts/bench_recording.py --baseline 6ac4bbf --compressions zstd zstd:1 none
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import types
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.analysis.metrics import MetricsAccumulator
from puncture_rt.config.loading import resolve
from puncture_rt.run.clocks.lockstep import simulate
from puncture_rt.service.ring import SharedRing
from puncture_rt.recording.writer import McapRecorder

REPO = Path(__file__).resolve().parents[1]
TARGET_US = 0.5
#: the default level, level 1 (the previous default, mcap's Default preset), lz4 and none
DEFAULT_COMPRESSIONS = ["zstd", "zstd:1", "lz4", "none"]


def _samples(n: int) -> tuple[np.ndarray, list[str]]:
    """``n`` real samples (a 1 s cosine run tiled, seq and t_ns continued) and the phase names."""
    cfg = resolve(REPO / "configs" / "paper-cosine.toml")
    res = simulate(cfg, duration_s=1.0)
    base = res.samples
    reps = -(-n // len(base))
    out = np.concatenate([base] * reps)[:n].copy()
    out["seq"] = np.arange(n, dtype=out["seq"].dtype)
    period = int(base["t_ns"][1] - base["t_ns"][0])
    out["t_ns"] = np.arange(n, dtype=out["t_ns"].dtype) * period
    return out, list(res.phase_names)


def _recorder_kw(spec: str) -> dict[str, Any]:
    """Recorder arguments of a ``--compressions`` entry: ``zstd``, ``zstd:LEVEL[:plain]``, ``lz4`` or ``none``."""
    name, _, rest = spec.partition(":")
    level = rest.partition(":")[0]
    return {"compression": name, **({"zstd_level": int(level)} if level else {})}


@contextlib.contextmanager
def _variant(spec: str) -> Iterator[None]:
    """Around a recorder's construction: ``zstd:LEVEL:plain`` lifts the fast strategy's hash_log cap."""
    if not spec.endswith(":plain"):
        yield
        return
    from puncture_rt.recording import compression as writer_compression

    saved = writer_compression.ZSTD_FAST_HASH_LOG
    writer_compression.ZSTD_FAST_HASH_LOG = 99  # no level's hash_log is above it: the level's own parameters
    try:
        yield
    finally:
        writer_compression.ZSTD_FAST_HASH_LOG = saved


@dataclass(frozen=True)
class _Impl:
    """The three pieces of the I/O process's sample path, from one revision."""

    recorder: Any
    ring: Any
    metrics: Any


CURRENT = _Impl(McapRecorder, SharedRing, MetricsAccumulator)


def _baseline(rev: str) -> _Impl:
    """The recorder, ring and metrics accumulator as they were at git revision ``rev``.

    Their files are loaded beside the current ones, and so are the recorder's helpers
    (``recording/layout.py``, ``recording/chunk.py``, where ``rev`` has them): while the
    old files run their imports, those module names point at the old helpers, so an old
    writer is measured with its own chunk builder. A file that ``rev`` has unchanged is the
    current module itself (so that its compiled kernels are the current ones). The rest of
    the package is current.
    """
    def source(rel: str) -> str | None:
        try:
            return subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:src/puncture_rt/{rel}"],
                                  capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError):
            return None

    loaded: dict[str, Any] = {}
    helpers = ("recording/layout.py", "recording/chunk.py", "recording/compression.py",
               "recording/summary_section.py")  # what a revision's writer imports of its own
    saved = {"puncture_rt." + rel[:-3].replace("/", "."): None for rel in helpers}
    saved = {name: sys.modules.get(name) for name in saved}
    try:
        for rel in (*helpers, "recording/writer.py", "service/ring.py", "analysis/metrics.py"):
            src = source(rel)
            if src is None:
                if rel.startswith("recording/") and rel != "recording/writer.py":
                    continue  # that revision's writer did not have this helper
                raise SystemExit(f"bench_recording.py: cannot read {rel} at revision {rev!r}")
            if src == (REPO / "src" / "puncture_rt" / rel).read_text():
                # unchanged: the current module itself. A copy's kernels (metrics' @njit) would
                # not be the ahead-of-time ones, which are looked up by module name: they
                # would run interpreted and make the baseline look ten times slower
                loaded[rel] = importlib.import_module("puncture_rt." + rel[:-3].replace("/", "."))
                continue
            mod = types.ModuleType(f"baseline_{rel.replace('/', '_')[:-3]}")
            sys.modules[mod.__name__] = mod  # dataclasses look their module up
            exec(compile(src, f"{rev}:{rel}", "exec"), mod.__dict__)  # noqa: S102 - our own files
            loaded[rel] = mod
            if rel in helpers:
                sys.modules["puncture_rt." + rel[:-3].replace("/", ".")] = mod
    finally:
        for name, old in saved.items():
            if old is not None:
                sys.modules[name] = old
            else:
                sys.modules.pop(name, None)
    return _Impl(loaded["recording/writer.py"].McapRecorder, loaded["service/ring.py"].SharedRing,
                 loaded["analysis/metrics.py"].MetricsAccumulator)


def _writer_us(samples: np.ndarray, names: list[str], block: int, compression: str,
               path: Path, impl: _Impl = CURRENT) -> tuple[float, float]:
    """(wall, CPU) µs per sample of writing ``samples`` in blocks and closing the file."""
    t0, c0 = time.perf_counter_ns(), time.process_time_ns()
    with _variant(compression):
        rec = impl.recorder(path, t0_ns=1_765_000_000_000_000_000, **_recorder_kw(compression))
    for i in range(0, len(samples), block):
        rec.write_samples(samples[i:i + block], names)
    rec.close()
    n = len(samples)
    return (time.perf_counter_ns() - t0) / 1e3 / n, (time.process_time_ns() - c0) / 1e3 / n


def _io_path_us(samples: np.ndarray, names: list[str], block: int, compression: str,
                path: Path, impl: _Impl = CURRENT) -> tuple[float, float]:
    """(wall, CPU) µs per sample of the I/O process's per-poll work, the ring fill untimed.

    The ring holds every sample, filled before the clock starts; the timed loop then
    drains it ``block`` samples per poll. (Timing each poll instead would add the clocks'
    own cost: ``process_time_ns`` is a system call, microseconds in a VM.)
    """
    ring = impl.ring.create(len(samples))
    try:
        for t in samples.tolist():
            ring.emit(tuple(t))
        if ring.drops:
            raise RuntimeError(f"ring dropped {ring.drops} samples")
        with _variant(compression):
            rec = impl.recorder(path, t0_ns=1_765_000_000_000_000_000, **_recorder_kw(compression))
        acc = impl.metrics()
        t0, c0 = time.perf_counter_ns(), time.process_time_ns()
        while True:
            got = ring.read_samples(block)
            if not len(got):
                break
            rec.write_samples(got, names)
            acc.add(got)
        acc.result(names)
        rec.close()
        timed, cpu = time.perf_counter_ns() - t0, time.process_time_ns() - c0
    finally:
        ring.close()
    return timed / 1e3 / len(samples), cpu / 1e3 / len(samples)


def _records(path: Path) -> list[Any]:
    """The file's records with every chunk decompressed: what a reader gets, whatever the compressor.

    Chunk indexes, the summary offsets and the footer are left out: they hold byte offsets in
    the file, which move with the compressed sizes.
    """
    from mcap.records import Chunk, ChunkIndex, Footer, SummaryOffset
    from mcap.stream_reader import StreamReader

    out: list[Any] = []
    with open(path, "rb") as f:
        for r in StreamReader(f, emit_chunks=True).records:
            if isinstance(r, Chunk):
                if r.compression == "zstd":
                    import zstandard

                    data = zstandard.ZstdDecompressor().decompress(r.data)
                elif r.compression == "lz4":
                    import lz4.frame

                    data = lz4.frame.decompress(r.data)
                else:
                    data = bytes(r.data)
                out.append(("chunk", r.message_start_time, r.message_end_time, r.uncompressed_size,
                            r.uncompressed_crc, data))
            elif not isinstance(r, ChunkIndex | SummaryOffset | Footer):
                out.append(r)
    return out


def _zstd_alone(samples: np.ndarray, names: list[str], levels: list[int], rounds: int,
                tmp: Path) -> list[dict[str, object]]:
    """The compressor alone on a recording's chunks: each level plain and with the recorder's parameters.

    The chunks are the uncompressed records of ``samples`` as the recorder lays them out (a
    ``none`` recording, default chunk size). Per round, each compressor compresses every chunk
    once, plain and ours in alternating order, so that both see the same load; the figure is
    the median, over rounds, of ours ÷ plain (CPU time), with each one's median µs per sample.
    """
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from puncture_rt.recording import compression as writer_compression

    p = tmp / "chunks.mcap"
    _writer_us(samples, names, 2048, "none", p)
    with open(p, "rb") as f:
        chunks = [bytes(r.data) for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    chunk_size = int(_param_default(McapRecorder, "chunk_size"))
    n = len(samples)

    def cpu_us(compress: Any) -> tuple[float, int]:
        c0 = time.process_time_ns()
        size = sum(len(compress(c)) for c in chunks)
        return (time.process_time_ns() - c0) / 1e3 / n, size

    rows: list[dict[str, object]] = []
    for level in levels:
        plain = zstandard.ZstdCompressor(level=level).compress  # what the writer used before
        params = writer_compression.zstd_parameters(zstandard, level, chunk_size)
        ours = zstandard.ZstdCompressor(compression_params=params).compress
        cpu_us(plain), cpu_us(ours)  # warm-up (the contexts' tables)
        tp, to, ratio = [], [], []
        for r in range(rounds):
            pair = (plain, ours) if r % 2 == 0 else (ours, plain)
            (a, sa), (b, sb) = cpu_us(pair[0]), cpu_us(pair[1])
            (x, size_plain), (y, size_ours) = ((a, sa), (b, sb)) if r % 2 == 0 else ((b, sb), (a, sa))
            tp.append(x)
            to.append(y)
            ratio.append(y / x)
        rows.append({"level": level, "hash_log_plain": zstandard.ZstdCompressionParameters.from_level(
                         level, source_size=chunk_size).hash_log, "hash_log_ours": params.hash_log,
                     "plain_cpu_us_per_sample_median": statistics.median(tp),
                     "ours_cpu_us_per_sample_median": statistics.median(to),
                     "cpu_ratio_median": statistics.median(ratio),
                     "cpu_ratio_quartiles": statistics.quantiles(ratio, n=4) if rounds > 1 else None,
                     "plain_bytes_per_sample": size_plain / n, "ours_bytes_per_sample": size_ours / n,
                     "size_ratio": size_ours / size_plain})
    return rows


def _param_default(fn: Any, name: str) -> Any:
    """The default of parameter ``name`` of ``fn``."""
    import inspect

    return inspect.signature(fn).parameters[name].default


def _default_level(recorder: Any) -> int | None:
    """The ``zstd_level`` a recorder class uses when none is given (None: it has no such argument)."""
    import inspect

    param = inspect.signature(recorder).parameters.get("zstd_level")
    return None if param is None else int(param.default)


def main() -> int:
    """Run the measurements and print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000, help="samples per measurement (default 100000)")
    ap.add_argument("--blocks", type=int, nargs="+", default=[20, 256, 2048], help="block sizes")
    ap.add_argument("--compressions", nargs="+", default=DEFAULT_COMPRESSIONS,
                    help="zstd (the recorder's default level), zstd:LEVEL, zstd:LEVEL:plain, lz4, none")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--markdown", action="store_true", help="also print README rows (stderr)")
    ap.add_argument("--baseline", metavar="REV", help="also measure the writer at this git revision, side by side")
    ap.add_argument("--zstd-alone", type=int, metavar="ROUNDS", default=0,
                    help="also time the compressor alone on the recording's chunks, each zstd level of "
                         "--compressions plain and with the recorder's parameters, ROUNDS interleaved rounds")
    args = ap.parse_args()
    load_start = os.getloadavg()[0]
    samples, names = _samples(args.samples)
    base = _baseline(args.baseline) if args.baseline else None
    results: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory() as tmp:
        # untimed: the first recorder imports mcap's records and the compressor (the I/O
        # process does that once, before the run), which repeat 1 would otherwise count
        for comp in args.compressions:
            for impl in (CURRENT, base) if base is not None else (CURRENT,):
                _writer_us(samples[:4096], names, 256, comp, Path(tmp) / "warm-up.mcap", impl)
        for comp in args.compressions:
            for block in args.blocks:
                p = Path(tmp) / f"{comp}-{block}.mcap"
                pb = Path(tmp) / f"{comp}-{block}-baseline.mcap"
                w, wb, io, iob = [], [], [], []
                for _ in range(args.repeat):  # interleaved, so that both see the same machine load
                    w.append(_writer_us(samples, names, block, comp, p))
                    if base is not None:
                        wb.append(_writer_us(samples, names, block, comp, pb, base))
                size = p.stat().st_size
                same = p.read_bytes() == pb.read_bytes() if base is not None else None
                # the same messages, indexes and metadata, compressed or not (other zstd
                # parameters give other bytes for the same records)
                same_records = same or _records(p) == _records(pb) if base is not None else None
                for _ in range(args.repeat):
                    io.append(_io_path_us(samples, names, block, comp, p))
                    if base is not None:
                        iob.append(_io_path_us(samples, names, block, comp, pb, base))
                row: dict[str, object] = {
                    "compression": comp, "block": block,
                    "writer_us_per_sample_median": statistics.median(x for x, _ in w),
                    "writer_cpu_us_per_sample_median": statistics.median(c for _, c in w),
                    "io_path_us_per_sample_median": statistics.median(x for x, _ in io),
                    "io_path_cpu_us_per_sample_median": statistics.median(c for _, c in io),
                    "io_path_us_per_sample_runs": [x for x, _ in io],
                    "file_bytes_per_sample": size / len(samples)}
                if base is not None:
                    bw = statistics.median(c for _, c in wb)
                    bio = statistics.median(c for _, c in iob)
                    row["baseline"] = {
                        "rev": args.baseline, "same_file_bytes": same, "same_records": same_records,
                        "file_bytes_per_sample": pb.stat().st_size / len(samples),
                        "writer_cpu_us_per_sample_median": bw,
                        "io_path_cpu_us_per_sample_median": bio,
                        "writer_cpu_speedup": bw / float(row["writer_cpu_us_per_sample_median"]),  # type: ignore[arg-type]
                        "io_path_cpu_speedup": bio / float(row["io_path_cpu_us_per_sample_median"])}  # type: ignore[arg-type]
                results.append(row)
        default = int(_param_default(McapRecorder, "zstd_level"))
        levels = sorted({int(_recorder_kw(c).get("zstd_level", default)) for c in args.compressions
                         if c.startswith("zstd")}, reverse=True)
        alone = _zstd_alone(samples, names, levels, args.zstd_alone, Path(tmp)) if args.zstd_alone else None
    zstd = [r for r in results if r["compression"] == "zstd"]  # the default level: what a run records
    blocks = " ".join(str(b) for b in args.blocks)
    from puncture_rt.core.compile import jit

    out = {"samples": args.samples, "repeat": args.repeat, "sample_bytes": samples.dtype.itemsize,
           "jit": jit.describe(),  # the metrics' kernel: ahead of time (``aot``), numba's JIT or interpreted
           "zstd_level_default": _default_level(McapRecorder),
           **({"baseline_zstd_level_default": _default_level(base.recorder)} if base is not None else {}),
           "loadavg_1min_start": load_start, "loadavg_1min": os.getloadavg()[0], "nproc": os.cpu_count(),
           "results": results,
           **({"zstd_alone": alone} if alone is not None else {}),
           "target_us_per_sample": TARGET_US,
           "target_met_zstd_io_path_all_blocks": all(float(r["io_path_us_per_sample_median"]) <= TARGET_US  # type: ignore[arg-type]
                                                     for r in zstd) if zstd else None,
           # CPU time (process_time, all threads) is what the I/O process takes from the cores;
           # wall time also counts waiting for a core on a loaded machine
           "target_met_zstd_io_path_cpu_all_blocks": all(
               float(r["io_path_cpu_us_per_sample_median"]) <= TARGET_US for r in zstd) if zstd else None}  # type: ignore[arg-type]
    print(json.dumps(out, indent=2))
    if args.markdown:
        load = f"load average {out['loadavg_1min_start']:.1f}–{out['loadavg_1min']:.1f} on {out['nproc']} cores"
        comps = "" if args.compressions == DEFAULT_COMPRESSIONS else f" --compressions {' '.join(args.compressions)}"
        cmd = (f"`.venv/bin/python scripts/bench_recording.py --samples {args.samples} --repeat {args.repeat} "
               f"--blocks {blocks}{comps}{f' --baseline {args.baseline}' if args.baseline else ''} --markdown`")
        for r in zstd:
            io_us = float(r["io_path_us_per_sample_median"])  # type: ignore[arg-type]
            io_cpu = float(r["io_path_cpu_us_per_sample_median"])  # type: ignore[arg-type]
            w_cpu = float(r["writer_cpu_us_per_sample_median"])  # type: ignore[arg-type]
            size_b = float(r["file_bytes_per_sample"])  # type: ignore[arg-type]
            met = "met" if io_cpu <= TARGET_US else "**not met**"  # CPU: wall counts waiting for a core
            before = ""
            b = r.get("baseline")
            if isinstance(b, dict):
                before = (f"; before ({b['rev']}, its default level {out['baseline_zstd_level_default']}): "
                          f"{b['io_path_cpu_us_per_sample_median']:.2f} µs CPU, writer alone "
                          f"{b['writer_cpu_us_per_sample_median']:.2f} µs, {b['file_bytes_per_sample']:.0f} B/sample, "
                          f"measured interleaved")
            print(f"| recording cost in the I/O process, MCAP zstd (level {out['zstd_level_default']}, the default), "
                  f"blocks of {r['block']} | {io_cpu:.2f} µs/sample CPU ({io_us:.2f} µs wall), ring read + write + "
                  f"metrics (writer alone {w_cpu:.2f} µs CPU), {size_b:.0f} B/sample on disk{before}; {load}; "
                  f"target ≤ 0.5 µs CPU, {met} | {cmd} |", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

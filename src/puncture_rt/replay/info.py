"""``replay info``: what a recording holds (duration, rate, gaps, config, events)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.recording.reader import Recording, read_recording


def seq_gaps(seq: np.ndarray) -> list[tuple[int, int]]:
    """Gaps in a sequence of tick indices.

    Parameters
    ----------
    seq
        Tick indices in file order (``samples["seq"]``).

    Returns
    -------
    list of (int, int)
        ``(after_seq, missing_count)`` for every jump larger than one.
    """
    if len(seq) < 2:
        return []
    s = seq.astype(np.int64)
    d = np.diff(s)
    idx = np.flatnonzero(d > 1)
    return [(int(s[i]), int(d[i] - 1)) for i in idx]


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def config_summary(rec: Recording) -> dict[str, Any]:
    """Controller, scenario, rig name/backend, sources, software version and start time from metadata ``"run"``."""
    run_meta = rec.metadata.get("run", {})
    cfg = run_meta.get("config", {}) if isinstance(run_meta, dict) else {}
    run = cfg.get("run", cfg) if isinstance(cfg, dict) else {}
    rig = cfg.get("rig") if isinstance(cfg, dict) else None
    return {
        "controller": _get(run, "controller"),
        "scenario": _get(run, "scenario", "name"),
        "rig_name": _get(rig, "name") if isinstance(rig, dict) else run_meta.get("rig_name"),
        "backend": _get(rig, "backend") if isinstance(rig, dict) else run_meta.get("backend"),
        "run_source": _get(cfg, "run_source"),
        "rig_source": _get(cfg, "rig_source"),
        "software_version": run_meta.get("software_version"),
        "start_time": run_meta.get("start_time"),
    }


def info(path: str | Path, *, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Describe a recording.

    Parameters
    ----------
    path
        The ``.mcap`` recording.
    progress
        Called with (bytes read, file size) while reading.

    Returns
    -------
    dict
        JSON-ready: ``samples``, ``duration_s``, ``rate_hz`` (from the median ``t_ns``
        step), ``first_seq``/``last_seq``, ``gaps`` (list of ``[after_seq,
        missing_count]``), ``missing_total``, ``phases`` (name → sample count),
        ``config`` (controller, scenario, rig name/backend, ...), ``events``,
        ``metadata_names``, ``truncated`` and ``warning``.

    Raises
    ------
    RecordingError
        The file cannot be read.
    """
    rec = read_recording(path, progress=progress)
    s = rec.samples
    n = len(s)
    t_ns = s["t_ns"].astype(np.int64)
    step = float(np.median(np.diff(t_ns))) if n > 1 else None
    gaps = seq_gaps(s["seq"])
    phases: dict[str, int] = {}
    if n:
        idx, counts = np.unique(s["phase"], return_counts=True)
        for i, c in zip(idx.tolist(), counts.tolist()):
            phases[rec.phase_names[i] if i < len(rec.phase_names) else f"phase{i}"] = int(c)
    return {
        "path": str(path),
        "samples": n,
        # integer ns divided once: 2.0039, not 2.0039000000000002 (ns * 1e-9 rounds twice)
        "duration_s": int(t_ns[-1] - t_ns[0]) / 1e9 if n > 1 else 0.0,
        "rate_hz": (1e9 / step) if step else None,
        "first_seq": int(s["seq"][0]) if n else None,
        "last_seq": int(s["seq"][-1]) if n else None,
        "gaps": [list(g) for g in gaps],
        "missing_total": int(sum(m for _, m in gaps)),
        "phase_names": rec.phase_names,
        "phases": phases,
        "config": config_summary(rec),
        "events": rec.events,
        "metadata_names": sorted(rec.metadata),
        "schema_version": rec.schema_version,
        "truncated": rec.truncated,
        # info describes any MCAP file; the other replay commands refuse a foreign one (read_ours)
        "warning": "; ".join(w for w in (rec.foreign, rec.warning) if w) or None,
        "foreign": rec.foreign is not None,
    }

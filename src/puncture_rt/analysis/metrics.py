"""Tracking metrics of a run: RMSE and MAX of the force and position errors.

The paper reports force tracking as RMSE and MAX of ``e_f = f − f_d`` (in mN) and
position tracking as RMSE and MAX of ``e_p = x − x_d`` (µm). :func:`summarize` gives
both per phase and over the whole run, from the recorded samples, so that
``simulate``'s summary and ``replay metrics`` print the same numbers for the same data.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from puncture_rt.loop.lifecycle import State
from puncture_rt.recording.schema import SAMPLE_DTYPE


def running_samples(samples: np.ndarray) -> np.ndarray:
    """The samples taken while the scenario ran (lifecycle RUNNING): what the metrics cover.

    Armed, stop-ramp and fault samples are recorded but are not tracking.
    """
    return samples[samples["state"] == int(State.RUNNING)]


def _block(samples: np.ndarray) -> dict[str, Any]:
    """Metrics of one set of samples (a phase, a window, or the whole run)."""
    acc = _Acc()
    acc.add(samples)
    return acc.block()


def summarize(
    samples: np.ndarray,
    phase_names: list[str],
    *,
    position_window: dict[str, tuple[float, float]] | None = None,
) -> dict[str, Any]:
    """RMSE and MAX of the force and position errors, per phase and overall.

    Parameters
    ----------
    samples
        Recorded samples, :data:`~puncture_rt.recording.schema.SAMPLE_DTYPE`.
    phase_names
        Phase names indexed by ``samples["phase"]``.
    position_window
        Optional named time windows ``{name: (t_start_s, t_end_s)}`` (half-open,
        ``t_start_s <= t_s < t_end_s``), each summarised like a phase under ``"windows"``
        (e.g. the position metrics after the transient).

    Returns
    -------
    dict
        JSON-ready::

            {"overall": {"samples", "duration_s", "t_start_s", "t_end_s",
                         "force": {"rmse_uN", "max_uN", "rmse_mN", "max_mN", "non_finite"},
                         "position": {"rmse_um", "max_um", "non_finite"}},
             "phases": {name: {... same keys ..., "index": i}},
             "windows": {name: {..., "window_s": [t0, t1]}}}

        ``e_f = f_uN − f_ref_uN`` (µN; mN = µN·1e-3), ``e_p = x_um − x_ref_um`` (µm);
        RMSE = sqrt(mean(e²)), MAX = max |e|; non-finite errors are excluded and counted.
        Phases without samples are omitted. Metrics of an empty block are None.
    """
    if samples.dtype != SAMPLE_DTYPE:
        raise TypeError(f"samples must have SAMPLE_DTYPE, got {samples.dtype}")
    out: dict[str, Any] = {"overall": _block(samples), "phases": {}}
    if len(samples):
        phase = samples["phase"]
        for idx in np.unique(phase).tolist():
            name = phase_names[idx] if idx < len(phase_names) else f"phase{idx}"
            block = _block(samples[phase == idx])
            block["index"] = int(idx)
            out["phases"][name] = block
    if position_window:
        windows: dict[str, Any] = {}
        t = samples["t_s"]
        for name, (t0, t1) in position_window.items():
            block = _block(samples[(t >= t0) & (t < t1)])
            block["window_s"] = [float(t0), float(t1)]
            windows[name] = block
        out["windows"] = windows
    return out


class _Acc:
    """Running sums for one block (overall, a phase or a window); also what :func:`summarize` uses.

    RMSE = sqrt(Σe²/n) and MAX = max |e| over the finite errors; non-finite ones are counted.
    """

    __slots__ = ("n", "t0", "t1", "sf", "nf", "mf", "sp", "np_", "mp")

    def __init__(self) -> None:
        self.n = 0
        self.t0 = self.t1 = 0.0
        self.sf = self.sp = 0.0       # Σe²
        self.nf = self.np_ = 0        # finite count
        self.mf = self.mp = 0.0       # max |e|

    def add(self, s: np.ndarray) -> None:
        n = len(s)
        if not n:
            return
        if not self.n:
            self.t0 = float(s["t_s"][0])
        self.t1 = float(s["t_s"][-1])
        self.n += n
        for kind, e in (("f", s["f_un"] - s["f_ref_un"]), ("p", s["x_um"] - s["x_ref_um"])):
            fin = e[np.isfinite(e)]
            if not fin.size:
                continue
            sq, mx = float(np.dot(fin, fin)), float(np.max(np.abs(fin)))
            if kind == "f":
                self.sf += sq
                self.nf += int(fin.size)
                self.mf = max(self.mf, mx)
            else:
                self.sp += sq
                self.np_ += int(fin.size)
                self.mp = max(self.mp, mx)

    def block(self) -> dict[str, Any]:
        n = self.n
        rf = (self.sf / self.nf) ** 0.5 if self.nf else None
        mf = self.mf if self.nf else None
        return {
            "samples": n,
            "duration_s": self.t1 - self.t0 if n > 1 else 0.0,
            "t_start_s": self.t0 if n else None,
            "t_end_s": self.t1 if n else None,
            "force": {"rmse_uN": rf, "max_uN": mf, "rmse_mN": None if rf is None else rf * 1e-3,
                      "max_mN": None if mf is None else mf * 1e-3, "non_finite": n - self.nf},
            "position": {"rmse_um": (self.sp / self.np_) ** 0.5 if self.np_ else None,
                         "max_um": self.mp if self.np_ else None, "non_finite": n - self.np_},
        }


class MetricsAccumulator:
    """The :func:`summarize` result built block by block, in constant memory.

    For runs too long to keep in memory (the I/O process of ``run``). Only RUNNING
    samples count, as in :func:`running_samples`. It shares :func:`summarize`'s block
    arithmetic; the values differ only by summation order across blocks (relative 1e-12).
    Blocks are gathered (as bytes, a copy) to at least :attr:`BATCH` samples before they
    are added: the arithmetic is some 30 numpy calls whatever the size, about 2.5 µs a
    sample for the I/O process's blocks of 20.
    """

    BATCH = 2048

    def __init__(self) -> None:
        self._overall = _Acc()
        self._phases: dict[int, _Acc] = {}
        self._pending: list[bytes] = []
        self._n_pending = 0

    def add(self, block: np.ndarray) -> None:
        """Add a block of recorded samples (any states)."""
        self._pending.append(block.tobytes())
        self._n_pending += len(block)
        if self._n_pending >= self.BATCH:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        block = np.frombuffer(b"".join(self._pending), dtype=SAMPLE_DTYPE)
        self._pending, self._n_pending = [], 0
        # a structured-array selection copies field by field: skip it when it keeps everything
        running = block["state"] == int(State.RUNNING)
        s = block if running.all() else block[running]
        if not len(s):
            return
        self._overall.add(s)
        phase = s["phase"]
        phases = np.flatnonzero(np.bincount(phase)).tolist()  # np.unique sorts: 10x the cost
        for idx in phases:
            self._phases.setdefault(int(idx), _Acc()).add(s if len(phases) == 1 else s[phase == idx])

    def result(self, phase_names: list[str]) -> dict[str, Any]:
        """The summary, as :func:`summarize` returns it (no windows)."""
        self._flush()
        phases: dict[str, Any] = {}
        for idx in sorted(self._phases):
            name = phase_names[idx] if idx < len(phase_names) else f"phase{idx}"
            phases[name] = {**self._phases[idx].block(), "index": idx}
        return {"overall": self._overall.block(), "phases": phases}

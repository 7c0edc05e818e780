"""Tracking metrics of a run: RMSE and MAX of the force and position errors.

The paper reports force tracking as RMSE and MAX of ``e_f = f − f_d`` (in mN) and
position tracking as RMSE and MAX of ``e_p = x − x_d`` (µm). :func:`summarize` gives
both per phase and over the whole run, from the recorded samples, so that
``simulate``'s summary and ``replay metrics`` print the same numbers for the same data.

The sums behind them are one compiled kernel, :func:`metric_sums`: a single pass over
the samples that skips those not RUNNING and adds each error to the overall sums and to
its phase's, in sample order. The same kernel serves :func:`summarize` (a whole
recording), :class:`MetricsAccumulator` (blocks as they come: the I/O process of ``run``,
``simulate``, the sweep runner), so every path gives bit-identical numbers for the same
samples however they were split into blocks.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from puncture_rt import jit
from puncture_rt.loop.lifecycle import State
from puncture_rt.recording.schema import SAMPLE_DTYPE

# the sums of one block (overall, or one phase), at offset row·_K of the sums container
_N = 0        # samples
_T0 = 1       # t_s of the first, s
_T1 = 2       # t_s of the last, s
_SF = 3       # Σ e_f² over the finite force errors, µN²
_NF = 4       # finite force errors
_MF = 5       # max |e_f|, µN
_SP = 6       # Σ e_p², µm²
_NP = 7       # finite position errors
_MP = 8       # max |e_p|, µm
_K = 9
#: Rows of a sums container: the overall row, then one per phase index (uint8).
_ROWS = 1 + 256


def running_mask(samples: np.ndarray) -> np.ndarray:
    """True for the samples taken while the scenario ran (lifecycle RUNNING): what the metrics cover.

    Armed, stop-ramp and fault samples are recorded but are not tracking.
    """
    return samples["state"] == int(State.RUNNING)


def running_samples(samples: np.ndarray) -> np.ndarray:
    """The samples of :func:`running_mask` (a copy)."""
    return samples[running_mask(samples)]


@jit.njit(inline=True)
def _add(acc: jit.FloatBuf, o: int, e: float) -> None:
    """One error ``e`` into the (Σe², count, max|e|) at ``acc[o..o+2]``; a non-finite one is skipped."""
    if math.isfinite(e):
        acc[o] += e * e
        acc[o + 1] += 1.0
        a = abs(e)
        if a > acc[o + 2]:
            acc[o + 2] = a


@jit.njit(inline=True)
def _add_row(acc: jit.FloatBuf, o: int, t: float, ef: float, ep: float) -> None:
    """One sample (time, force error, position error) into the row at offset ``o``."""
    if acc[o + _N] == 0.0:
        acc[o + _T0] = t
    acc[o + _T1] = t
    acc[o + _N] += 1.0
    _add(acc, o + _SF, ef)
    _add(acc, o + _SP, ep)


@jit.njit
def metric_sums(t_s: Any, f_un: Any, f_ref_un: Any, x_um: Any, x_ref_um: Any, phase: Any, state: Any,
                n: int, running: int, acc: jit.FloatBuf) -> None:
    """Add the RUNNING samples among the first ``n`` to the sums in ``acc`` (overall row and phase rows).

    Columns of :data:`~puncture_rt.recording.schema.SAMPLE_DTYPE` (float s, µN, µm; the
    phase index and lifecycle state). Row r of ``acc`` (offset r·9) holds, in this order:
    samples, t of the first and of the last, and for e_f = f − f_d then e_p = x − x_d:
    Σe², count, max |e| over the finite errors. Row 0 is overall, row 1 + p phase p.
    """
    for i in range(n):
        if state[i] != running:
            continue
        t = t_s[i]
        ef = f_un[i] - f_ref_un[i]
        ep = x_um[i] - x_ref_um[i]
        _add_row(acc, 0, t, ef, ep)
        _add_row(acc, (1 + int(phase[i])) * _K, t, ef, ep)


def _sums(acc: jit.FloatBuf, samples: np.ndarray) -> None:
    """:func:`metric_sums` over ``samples`` (columns as views when compiled, lists when interpreted)."""
    cols: list[Any] = [samples[c] for c in ("t_s", "f_un", "f_ref_un", "x_um", "x_ref_um", "phase", "state")]
    if not jit.ENABLED:
        cols = [c.tolist() for c in cols]
    t, f, fr, x, xr, ph, st = cols
    metric_sums(t, f, fr, x, xr, ph, st, len(samples), int(State.RUNNING), acc)


def _block(acc: jit.FloatBuf, row: int) -> dict[str, Any]:
    """The JSON block of row ``row`` of a sums container."""
    o = row * _K
    n = int(acc[o + _N])
    nf, np_ = int(acc[o + _NF]), int(acc[o + _NP])
    rf = (acc[o + _SF] / nf) ** 0.5 if nf else None
    mf = float(acc[o + _MF]) if nf else None
    t0, t1 = float(acc[o + _T0]), float(acc[o + _T1])
    return {
        "samples": n,
        "duration_s": t1 - t0 if n > 1 else 0.0,
        "t_start_s": t0 if n else None,
        "t_end_s": t1 if n else None,
        "force": {"rmse_uN": rf, "max_uN": mf, "rmse_mN": None if rf is None else rf * 1e-3,
                  "max_mN": None if mf is None else mf * 1e-3, "non_finite": n - nf},
        "position": {"rmse_um": float((acc[o + _SP] / np_) ** 0.5) if np_ else None,
                     "max_um": float(acc[o + _MP]) if np_ else None, "non_finite": n - np_},
    }


def _phases(acc: jit.FloatBuf, phase_names: list[str]) -> dict[str, Any]:
    phases: dict[str, Any] = {}
    for idx in range(_ROWS - 1):
        if acc[(1 + idx) * _K + _N]:
            name = phase_names[idx] if idx < len(phase_names) else f"phase{idx}"
            phases[name] = {**_block(acc, 1 + idx), "index": idx}
    return phases


def summarize(
    samples: np.ndarray,
    phase_names: list[str],
    *,
    position_window: dict[str, tuple[float, float]] | None = None,
) -> dict[str, Any]:
    """RMSE and MAX of the force and position errors, per phase and overall, over the RUNNING samples.

    Parameters
    ----------
    samples
        Recorded samples, :data:`~puncture_rt.recording.schema.SAMPLE_DTYPE`; those not
        RUNNING (:func:`running_mask`) are skipped.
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
        RMSE = sqrt(Σe²/n) (summed in sample order), MAX = max |e|; non-finite errors
        are excluded and counted. Phases without samples are omitted. Metrics of an
        empty block are None.
    """
    if samples.dtype != SAMPLE_DTYPE:
        raise TypeError(f"samples must have SAMPLE_DTYPE, got {samples.dtype}")
    acc = MetricsAccumulator()
    acc.add(samples)
    out = acc.result(phase_names)
    if position_window:
        windows: dict[str, Any] = {}
        t = samples["t_s"]
        for name, (t0, t1) in position_window.items():
            w = MetricsAccumulator()
            w.add(samples[(t >= t0) & (t < t1)])
            block = w.result([])["overall"]
            block["window_s"] = [float(t0), float(t1)]
            windows[name] = block
        out["windows"] = windows
    return out


class MetricsAccumulator:
    """The :func:`summarize` result built block by block, in constant memory.

    For runs too long, or too many, to keep their samples (the I/O process of ``run``,
    ``simulate``, the sweep runner). Only RUNNING samples count. The sums run in sample
    order whatever the blocks, so the result equals :func:`summarize` of the whole
    exactly. Small blocks are gathered (as bytes, a copy) to at least :attr:`BATCH`
    samples before the kernel sees them, so the per-call cost (column views, the call)
    stays negligible for the I/O process's blocks of 20; a large block goes straight in,
    uncopied (it may be a lent buffer).
    """

    BATCH = 2048

    def __init__(self) -> None:
        self._acc = jit.zeros(_ROWS * _K)
        self._pending: list[bytes] = []
        self._n_pending = 0

    def add(self, block: np.ndarray) -> None:
        """Add a block of recorded samples (any states); it is not kept."""
        if len(block) >= self.BATCH:
            self._flush()
            _sums(self._acc, block)
            return
        self._pending.append(block.tobytes())
        self._n_pending += len(block)
        if self._n_pending >= self.BATCH:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        block = np.frombuffer(b"".join(self._pending), dtype=SAMPLE_DTYPE)
        self._pending, self._n_pending = [], 0
        _sums(self._acc, block)

    def overall(self) -> dict[str, Any]:
        """The ``"overall"`` block of :meth:`result` alone."""
        self._flush()
        return _block(self._acc, 0)

    def result(self, phase_names: list[str]) -> dict[str, Any]:
        """The summary, as :func:`summarize` returns it (no windows)."""
        self._flush()
        return {"overall": _block(self._acc, 0), "phases": _phases(self._acc, phase_names)}

"""Tracking metrics of a run: RMSE and MAX of the force and position errors.

The paper reports force tracking as RMSE and MAX of ``e_f = f − f_d`` (in mN) and
position tracking as RMSE and MAX of ``e_p = x − x_d`` (µm). :func:`summarize` gives
both per phase and over the whole run, from the recorded samples, so that
``simulate``'s summary and ``replay metrics`` print the same numbers for the same data.

The sums behind them are one compiled kernel, :func:`metric_sums`: a single pass over
the samples that skips those not RUNNING and adds each error to its phase's sums, in
sample order; the overall sums are the phases', added in phase order. The same kernel serves :func:`summarize` (a whole
recording), :class:`MetricsAccumulator` (blocks as they come: the I/O process of ``run``,
``simulate``, the sweep runner), so every path gives bit-identical numbers for the same
samples however they were split into blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from puncture_rt.core.compile import jit
from puncture_rt.core.lifecycle import State
from puncture_rt.core.sample import FIELD_NAMES, FLAG_LIMITED, SAMPLE_DTYPE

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

# positions of the fields the kernel reads in a SAMPLE_DTYPE record
_T_S = FIELD_NAMES.index("t_s")
_F_UN = FIELD_NAMES.index("f_un")
_F_REF_UN = FIELD_NAMES.index("f_ref_un")
_X_UM = FIELD_NAMES.index("x_um")
_X_REF_UM = FIELD_NAMES.index("x_ref_um")
_PHASE = FIELD_NAMES.index("phase")
_STATE = FIELD_NAMES.index("state")


def running_mask(samples: np.ndarray) -> np.ndarray:
    """True for the samples taken while the scenario ran (lifecycle RUNNING): what the metrics cover.

    Armed, stop-ramp and fault samples are recorded but are not tracking.
    """
    return samples["state"] == int(State.RUNNING)


def running_samples(samples: np.ndarray) -> np.ndarray:
    """The samples of :func:`running_mask` (a copy)."""
    return samples[running_mask(samples)]


@jit.njit
def running_values(state: jit.U8View, values: jit.FloatView, n: int, running: int, out: jit.FloatBuf, k: int) -> int:
    """Copy ``values[i]`` of the RUNNING samples among the first ``n`` to ``out[k], out[k+1], ...``.

    ``state`` and ``values``: columns of the same samples (views or lists); ``out`` must
    have room for ``n`` more. Returns the next free index of ``out``. The selection of
    :func:`running_mask`, without its temporary mask and copy (the sweep's command trace).
    """
    for i in range(n):
        if state[i] == running:
            out[k] = values[i]
            k += 1
    return k


@jit.njit(inline=True)
def _err(s: float, c: float, m: float, e: float) -> tuple[float, float, float]:
    """(Σe², count, max|e|) with the error ``e`` added; a non-finite one is skipped."""
    if math.isfinite(e):
        s += e * e
        c += 1.0
        a = abs(e)
        if a > m:
            m = a
    return s, c, m


@jit.njit(inline=True)
def _load(acc: jit.FloatBuf, o: int) -> tuple[float, float, float, float, float, float, float, float, float]:
    return acc[o], acc[o + 1], acc[o + 2], acc[o + 3], acc[o + 4], acc[o + 5], acc[o + 6], acc[o + 7], acc[o + 8]


# (11 parameters: one phase's nine accumulator slots stored at once from registers, inlined
# into the metrics kernel: a tuple or array argument would allocate per call)
@jit.njit(inline=True)
def _store(acc: jit.FloatBuf, o: int, n: float, t0: float, t1: float, sf: float, nf: float, mf: float,
           sp: float, np_: float, mp: float) -> None:
    acc[o], acc[o + 1], acc[o + 2], acc[o + 3], acc[o + 4] = n, t0, t1, sf, nf
    acc[o + 5], acc[o + 6], acc[o + 7], acc[o + 8] = mf, sp, np_, mp


@jit.njit
def metric_sums(samples: jit.SampleBuf, n: int, running: int, acc: jit.FloatBuf) -> None:
    """Add the RUNNING samples among the first ``n`` of ``samples`` to the sums in ``acc``.

    ``samples``: SAMPLE_DTYPE records (compiled), or tuples of their fields in the same
    order (interpreted). Row r of ``acc`` (offset r·9) holds, in this order: samples,
    t_s of the first and of the last, and for e_f = f − f_d then e_p = x − x_d: Σe²,
    count, max |e| over the finite errors (µN, µm). Row 1 + p is phase p, summed in
    sample order (the row lives in locals while its phase lasts). Row 0, overall,
    gets the count and times only: its sums are the phases' (:func:`_overall`).
    """
    on, ot0, ot1 = acc[_N], acc[_T0], acc[_T1]
    o = -1
    pn = pt0 = pt1 = sf = nf = mf = sp = np_ = mp = 0.0
    for i in range(n):
        s = samples[i]
        if s[_STATE] != running:
            continue
        t = s[_T_S]
        if on == 0.0:
            ot0 = t
        on += 1.0
        ot1 = t
        po = (1 + int(s[_PHASE])) * _K
        if po != o:
            if o >= 0:
                _store(acc, o, pn, pt0, pt1, sf, nf, mf, sp, np_, mp)
            o = po
            pn, pt0, pt1, sf, nf, mf, sp, np_, mp = _load(acc, o)
        if pn == 0.0:
            pt0 = t
        pn += 1.0
        pt1 = t
        sf, nf, mf = _err(sf, nf, mf, s[_F_UN] - s[_F_REF_UN])
        sp, np_, mp = _err(sp, np_, mp, s[_X_UM] - s[_X_REF_UM])
    acc[_N], acc[_T0], acc[_T1] = on, ot0, ot1
    if o >= 0:
        _store(acc, o, pn, pt0, pt1, sf, nf, mf, sp, np_, mp)


def _sums(acc: jit.FloatBuf, samples: np.ndarray) -> None:
    """:func:`metric_sums` over ``samples`` (the records themselves when compiled, tuples when interpreted)."""
    rows: Any = samples
    if not jit.ENABLED:  # a numpy record's fields are slow to read one by one in Python
        rows = list(zip(*(samples[name].tolist() for name in FIELD_NAMES[:_STATE + 1])))
    metric_sums(rows, len(samples), int(State.RUNNING), acc)


def _overall(acc: jit.FloatBuf) -> list[float]:
    """Row 0 with its sums: the phase rows' in phase order (max of the maxima)."""
    row = [float(v) for v in acc[0:_K]]
    for p in range(1, _ROWS):
        o = p * _K
        if acc[o + _N]:
            for j in (_SF, _NF, _SP, _NP):
                row[j] += acc[o + j]
            for j in (_MF, _MP):
                row[j] = max(row[j], float(acc[o + j]))
    return row


def _block(acc: Any, o: int = 0) -> dict[str, Any]:
    """The JSON block of the row at offset ``o`` of ``acc``."""
    n = int(acc[o + _N])
    nf, np_ = int(acc[o + _NF]), int(acc[o + _NP])
    rf = float((acc[o + _SF] / nf) ** 0.5) if nf else None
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
            phases[name] = {**_block(acc, (1 + idx) * _K), "index": idx}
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
        Recorded samples, :data:`~puncture_rt.core.sample.SAMPLE_DTYPE`; those not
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
        RMSE = sqrt(Σe²/n) (a phase's Σ in sample order, overall the phases' in phase order), MAX = max |e|; non-finite errors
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
        return _block(_overall(self._acc))

    def result(self, phase_names: list[str]) -> dict[str, Any]:
        """The summary, as :func:`summarize` returns it (no windows)."""
        self._flush()
        return {"overall": _block(_overall(self._acc)), "phases": _phases(self._acc, phase_names)}


# --- windowed metrics of a long run (the session study, docs/session.md) ------------------------




@dataclass(frozen=True, slots=True)
class WindowMetrics:
    """Tracking, chattering and adaptation over one window (or a span of windows) of RUNNING samples.

    Attributes
    ----------
    t0_s, t1_s
        First and last sample time, s.
    samples
        RUNNING samples in it.
    force_rmse_uN, force_max_uN
        RMSE and max of |f − f_d|, µN.
    chatter_V
        rms of the command u above :data:`~puncture_rt.analysis.spectrum.CHATTER_HZ`, V
        (over a span: the rms of its windows').
    k_hat_max_um_s2, k_hat_end_um_s2
        Largest and last k̂, µm/s².
    limited_share
        Share of ticks whose command the supervisor limited, 0 … 1.
    """

    t0_s: float
    t1_s: float
    samples: int
    force_rmse_uN: float
    force_max_uN: float
    chatter_V: float
    k_hat_max_um_s2: float
    k_hat_end_um_s2: float
    limited_share: float

    def to_dict(self) -> dict[str, float | int]:
        """JSON-ready form."""
        return {f: getattr(self, f) for f in self.__slots__}


def span(windows: list[WindowMetrics], t0_s: float, t1_s: float) -> WindowMetrics | None:
    """The windows that lie inside [t0_s, t1_s] pooled into one (None: none does).

    RMSE and chatter pool as the rms of the windows' (sample-weighted), MAX and k̂ max as
    the max, the limited share as the sample-weighted mean.
    """
    w = [x for x in windows if x.t0_s >= t0_s - 1e-9 and x.t1_s <= t1_s + 1e-9]
    if not w:
        return None
    n = sum(x.samples for x in w)
    return WindowMetrics(
        t0_s=w[0].t0_s, t1_s=w[-1].t1_s, samples=n,
        force_rmse_uN=math.sqrt(sum(x.force_rmse_uN ** 2 * x.samples for x in w) / n),
        force_max_uN=max(x.force_max_uN for x in w),
        chatter_V=math.sqrt(sum(x.chatter_V ** 2 * x.samples for x in w) / n),
        k_hat_max_um_s2=max(x.k_hat_max_um_s2 for x in w), k_hat_end_um_s2=w[-1].k_hat_end_um_s2,
        limited_share=sum(x.limited_share * x.samples for x in w) / n)


class WindowedMetrics:
    """:class:`WindowMetrics` of consecutive windows of a run, built block by block in constant memory.

    Feed it every block of samples (``simulate(..., observe=wm.add, keep_samples=False)``);
    RUNNING samples fill windows of ``window_s`` (a last partial window is kept when it
    holds at least half a window). Offline analysis, not the loop: plain numpy.

    Parameters
    ----------
    window_s
        Window length, s.
    dt_s
        Sample period, s (for the chatter band).
    """

    #: the sample fields a window reads; only these are buffered (a whole 132 B record per
    #: sample cost about as much as the compiled tick itself in an hour-long session)
    _FIELDS = ("t_s", "f_un", "f_ref_un", "u_v", "k_hat", "flags")

    def __init__(self, window_s: float, dt_s: float) -> None:
        self.dt_s = dt_s
        self.n = max(4, round(window_s / dt_s))
        self._buf = {f: np.zeros(self.n, dtype=SAMPLE_DTYPE[f]) for f in self._FIELDS}
        self._k = 0
        self.windows: list[WindowMetrics] = []

    def add(self, block: np.ndarray) -> None:
        """Add a block of recorded samples (any states; the block may be lent)."""
        running = block["state"] == int(State.RUNNING)
        every = bool(running.all())
        cols = {f: block[f] if every else block[f][running] for f in self._FIELDS}
        m = len(cols["t_s"])
        i = 0
        while i < m:
            take = min(self.n - self._k, m - i)
            for f in self._FIELDS:
                self._buf[f][self._k:self._k + take] = cols[f][i:i + take]
            self._k += take
            i += take
            if self._k == self.n:
                self._close(self._buf, self.n)
                self._k = 0

    def finish(self) -> list[WindowMetrics]:
        """Close a last partial window of at least half a window; return all windows."""
        if self._k >= self.n // 2:
            self._close(self._buf, self._k)
        self._k = 0
        return self.windows

    def _close(self, buf: dict[str, np.ndarray], k: int) -> None:
        from puncture_rt.analysis.spectrum import band_rms

        e = np.abs(buf["f_un"][:k] - buf["f_ref_un"][:k])
        t, kh = buf["t_s"], buf["k_hat"]
        self.windows.append(WindowMetrics(
            t0_s=float(t[0]), t1_s=float(t[k - 1]), samples=k,
            force_rmse_uN=float(np.sqrt(np.mean(e * e))), force_max_uN=float(np.max(e)),
            chatter_V=band_rms(buf["u_v"][:k], self.dt_s),
            k_hat_max_um_s2=float(np.max(kh[:k])), k_hat_end_um_s2=float(kh[k - 1]),
            limited_share=float(np.mean((buf["flags"][:k] & FLAG_LIMITED) != 0))))

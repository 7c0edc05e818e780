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


def _err_stats(e: np.ndarray) -> dict[str, float | None]:
    """RMSE and MAX (max |e|) of an error vector, ignoring NaN; None if empty."""
    finite = e[np.isfinite(e)]
    if finite.size == 0:
        return {"rmse": None, "max": None}
    return {"rmse": float(np.sqrt(np.mean(finite * finite))), "max": float(np.max(np.abs(finite)))}


def _block(samples: np.ndarray) -> dict[str, Any]:
    """Metrics of one set of samples (a phase, a window, or the whole run)."""
    n = int(len(samples))
    duration = float(samples["t_s"][-1] - samples["t_s"][0]) if n > 1 else 0.0
    e_f = samples["f_uN"] - samples["f_ref_uN"]
    e_p = samples["x_um"] - samples["x_ref_um"]
    f = _err_stats(e_f)
    p = _err_stats(e_p)
    nan_f = int(np.count_nonzero(~np.isfinite(e_f)))
    nan_p = int(np.count_nonzero(~np.isfinite(e_p)))
    return {
        "samples": n,
        "duration_s": duration,
        "t_start_s": float(samples["t_s"][0]) if n else None,
        "t_end_s": float(samples["t_s"][-1]) if n else None,
        "force": {
            "rmse_uN": f["rmse"],
            "max_uN": f["max"],
            "rmse_mN": None if f["rmse"] is None else f["rmse"] * 1e-3,
            "max_mN": None if f["max"] is None else f["max"] * 1e-3,
            "non_finite": nan_f,
        },
        "position": {"rmse_um": p["rmse"], "max_um": p["max"], "non_finite": nan_p},
    }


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

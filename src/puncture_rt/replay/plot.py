"""``replay plot``: the paper's tracking figure (Figs. 5/7) from a recording, as PNG.

Five stacked panels sharing the time axis: force and its reference (µN), force error
(µN), position and its reference (µm), position error (µm), and the piezo command u (V,
with the controller's output before limits dashed); phases are shaded and named.
matplotlib is imported only here (the ``plot`` extra).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.core.errors import PunctureError, RecordingError
from puncture_rt.core.output import save_figure
from puncture_rt.recording.reader import read_ours


class PlotUnavailableError(PunctureError, ImportError):
    """matplotlib is not installed."""

    exit_code = 3

    def __init__(self) -> None:
        super().__init__("plotting needs matplotlib: install the 'plot' extra: pip install 'puncture-rt[plot]'")


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise PlotUnavailableError() from exc
    return plt


def _phase_spans(phase: np.ndarray, t: np.ndarray) -> list[tuple[int, float, float]]:
    """Contiguous runs of one phase index: (index, t_start_s, t_end_s)."""
    if len(phase) == 0:
        return []
    cuts = np.flatnonzero(phase[1:] != phase[:-1]) + 1
    starts = np.concatenate(([0], cuts))
    ends = np.concatenate((cuts, [len(phase)]))
    return [(int(phase[a]), float(t[a]), float(t[b - 1])) for a, b in zip(starts.tolist(), ends.tolist())]


def plot(path: str | Path, out: str | Path, *, title: str | None = None, dpi: int = 120,
         progress: Callable[[int, int], None] | None = None, force: bool = False) -> dict[str, Any]:
    """Plot force/position tracking of a recording to a PNG file.

    Parameters
    ----------
    path
        The ``.mcap`` recording.
    out
        The PNG file to write.
    title
        Figure title (default: controller and file name).
    dpi
        Resolution, dots per inch.
    progress
        Called with (bytes read, file size) while reading.
    force
        Replace an existing ``out`` (never the recording itself; see :mod:`puncture_rt.core.output`).

    Returns
    -------
    dict
        JSON-ready: ``{"path", "out", "samples", "truncated", "warning"}``.

    Raises
    ------
    PlotUnavailableError
        matplotlib is not installed.
    RecordingError
        The recording cannot be read.
    """
    plt = _pyplot()
    rec = read_ours(path, progress=progress)
    s = rec.samples
    t = s["t_s"]
    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(9.0, 11.0), constrained_layout=True)
    try:
        ax_f, ax_ef, ax_x, ax_ex, ax_u = axes
        ax_f.plot(t, s["f_ref_un"], "k--", lw=1.0, label="$f_d$ (reference)")
        ax_f.plot(t, s["f_un"], "C0", lw=0.8, label="$f$ (measured)")
        ax_f.set_ylabel("force (µN)")
        ax_ef.plot(t, s["f_un"] - s["f_ref_un"], "C3", lw=0.8)
        ax_ef.set_ylabel("$e_f$ (µN)")
        ax_x.plot(t, s["x_ref_um"], "k--", lw=1.0, label="$x_d$ (reference)")
        ax_x.plot(t, s["x_um"], "C2", lw=0.8, label="$x$ (measured)")
        ax_x.set_ylabel("position (µm)")
        ax_ex.plot(t, s["x_um"] - s["x_ref_um"], "C1", lw=0.8)
        ax_ex.set_ylabel("$e_p$ (µm)")
        ax_u.plot(t, s["u_raw_v"], color="C4", ls="--", lw=0.6, label="controller output (before limits)")
        ax_u.plot(t, s["u_v"], "C4", lw=0.8, label="$u$ (written)")
        u_fin = s["u_v"][np.isfinite(s["u_v"])]
        if u_fin.size:  # scale to what was written; an unlimited output would flatten it
            lo, hi = float(u_fin.min()), float(u_fin.max())
            pad = 0.1 * (hi - lo) or 1.0
            ax_u.set_ylim(lo - pad, hi + pad)
        ax_u.set_ylabel("$u$ (V)")
        ax_u.set_xlabel("time (s)")
        for ax in (ax_f, ax_x, ax_u):
            ax.legend(loc="upper left", fontsize="small")
        for k, (idx, t0, t1) in enumerate(_phase_spans(s["phase"], t)):
            name = rec.phase_names[idx] if idx < len(rec.phase_names) else f"phase{idx}"
            for ax in axes:
                ax.axvspan(t0, t1, color=f"C{idx % 10}", alpha=0.08 if k % 2 else 0.14, lw=0)
            ax_f.text((t0 + t1) / 2, 1.01, name, transform=ax_f.get_xaxis_transform(),
                      ha="center", va="bottom", fontsize="small")
        after = np.flatnonzero(s["state"] >= 3)  # stopping, finished, fault: the stop ramp and after
        if after.size:
            t_stop = float(t[after[0]])
            for ax in axes:
                ax.axvspan(t_stop, float(t[-1]), facecolor="none", edgecolor="0.5", hatch="//", lw=0)
            ax_f.text(t_stop, 0.98, " stop ramp", transform=ax_f.get_xaxis_transform(), ha="left", va="top",
                      fontsize="small", color="0.3")
        for ax in axes:
            ax.grid(True, lw=0.3)
        controller = rec.metadata.get("run", {}).get("config", {})
        controller = controller.get("run", controller).get("controller") if isinstance(controller, dict) else None
        label = title or f"{controller or 'run'} — {Path(path).name}"
        if rec.truncated:
            label += " (truncated)"
        fig.suptitle(label)
        save_figure(fig, out, dpi=dpi, force=force, inputs=[path])
    finally:
        plt.close(fig)
    return {"path": str(path), "out": str(out), "samples": int(len(s)),
            "truncated": rec.truncated, "warning": rec.warning}

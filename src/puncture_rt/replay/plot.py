"""``replay plot``: the paper's tracking figure (Figs. 5/7) from a recording, as PNG.

Five stacked panels sharing the time axis: force and its reference (µN), force error
(µN), position and its reference (µm), position error (µm), and the piezo command u (V,
with the controller's output before limits dashed); phases are shaded and named, the armed
period (before the run starts) is shaded apart, and the recorded events are marked:
each phase start (thin line), a phase ended by a force drop (the chorion giving way,
orange) and a fault (red, with its check). The error panels are scaled to the running
samples: the stop ramp after a fault would otherwise flatten the tracking error.
matplotlib is imported only here (the ``plot`` extra).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.core.errors import PunctureError, RecordingError
from puncture_rt.core.lifecycle import State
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


def default_out(path: str | Path) -> Path:
    """The PNG a plot of ``path`` goes to when none is named: beside it, ``run.mcap`` → ``run.png``."""
    return Path(path).with_suffix(".png")


def _limits(values: np.ndarray, keep: np.ndarray) -> tuple[float, float] | None:
    """y limits (10 % margin) over the finite ``values`` where ``keep``; None when there are none."""
    v = values[keep & np.isfinite(values)]
    if not v.size:
        return None
    lo, hi = float(v.min()), float(v.max())
    pad = 0.1 * (hi - lo) or 1.0
    return lo - pad, hi + pad


def _mark_events(axes: Any, events: list[dict[str, Any]]) -> dict[str, int]:
    """Vertical lines at the recorded phase starts, give-ways and faults; returns how many of each."""
    counts = {"phase_starts": 0, "give_ways": 0, "faults": 0}
    top = axes[0]
    for ev in events:
        kind, t_s = ev.get("kind"), float(ev.get("t_ns", 0)) / 1e9
        detail = ev.get("detail") or {}
        if kind == "phase" and int(detail.get("index", 0)) > 0:
            counts["phase_starts"] += 1
            for ax in axes:
                ax.axvline(t_s, color="0.35", lw=0.6, ls=":")
        elif kind == "phase_end" and detail.get("reason") == "force_drop":
            counts["give_ways"] += 1
            for ax in axes:
                ax.axvline(t_s, color="C1", lw=1.0)
            top.annotate("chorion gives way", (t_s, 0.9), xycoords=top.get_xaxis_transform(), xytext=(3, 0),
                         textcoords="offset points", fontsize="small", color="C1")
        elif kind == "fault":
            counts["faults"] += 1
            for ax in axes:
                ax.axvline(t_s, color="red", lw=1.2)
            top.annotate(f"fault: {detail.get('check', '?')}", (t_s, 0.78), xycoords=top.get_xaxis_transform(),
                         xytext=(3, 0), textcoords="offset points", fontsize="small", color="red")
    return counts


def plot(path: str | Path, out: str | Path | None = None, *, title: str | None = None, dpi: int = 120,
         progress: Callable[[int, int], None] | None = None, force: bool = False) -> dict[str, Any]:
    """Plot force/position tracking of a recording to a PNG file.

    Parameters
    ----------
    path
        The ``.mcap`` recording.
    out
        The PNG file to write (default: :func:`default_out`, beside the recording).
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
        JSON-ready: ``{"path", "out", "samples", "marks", "truncated", "warning"}``; ``marks``
        counts the events marked (``phase_starts``, ``give_ways``, ``faults``).

    Raises
    ------
    PlotUnavailableError
        matplotlib is not installed.
    RecordingError
        The recording cannot be read.
    """
    plt = _pyplot()
    out = default_out(path) if out is None else out
    rec = read_ours(path, progress=progress)
    s = rec.samples
    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(9.0, 11.0), constrained_layout=True)
    try:
        _tracking_panels(axes, s)
        _shade_states(axes, s, rec.phase_names)
        marks = _mark_events(axes, rec.events)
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
    return {"path": str(path), "out": str(out), "samples": int(len(s)), "marks": marks,
            "truncated": rec.truncated, "warning": rec.warning}


def _tracking_panels(axes: Any, s: np.ndarray) -> None:
    """Force, force error, position, position error and the command, each against its reference."""
    t = s["t_s"]
    running = s["state"] == State.RUNNING
    ax_f, ax_ef, ax_x, ax_ex, ax_u = axes
    ax_f.plot(t, s["f_ref_un"], "k--", lw=1.0, label="$f_d$ (reference)")
    ax_f.plot(t, s["f_un"], "C0", lw=0.8, label="$f$ (measured)")
    ax_f.set_ylabel("force (µN)")
    e_f = s["f_un"] - s["f_ref_un"]
    ax_ef.plot(t, e_f, "C3", lw=0.8)
    ax_ef.set_ylabel("$e_f$ (µN)")
    ax_x.plot(t, s["x_ref_um"], "k--", lw=1.0, label="$x_d$ (reference)")
    ax_x.plot(t, s["x_um"], "C2", lw=0.8, label="$x$ (measured)")
    ax_x.set_ylabel("position (µm)")
    e_p = s["x_um"] - s["x_ref_um"]
    ax_ex.plot(t, e_p, "C1", lw=0.8)
    ax_ex.set_ylabel("$e_p$ (µm)")
    for ax, err in ((ax_ef, e_f), (ax_ex, e_p)):  # the tracking error, not the stop ramp's
        lim = _limits(err, running)
        if lim is not None:
            ax.set_ylim(*lim)
    ax_u.plot(t, s["u_raw_v"], color="C4", ls="--", lw=0.6, label="controller output (before limits)")
    ax_u.plot(t, s["u_v"], "C4", lw=0.8, label="$u$ (written)")
    u_lim = _limits(s["u_v"], np.ones(len(s), bool))
    if u_lim is not None:  # scale to what was written; an unlimited output would flatten it
        ax_u.set_ylim(*u_lim)
    ax_u.set_ylabel("$u$ (V)")
    ax_u.set_xlabel("time (s)")
    for ax in (ax_f, ax_x, ax_u):
        ax.legend(loc="upper left", fontsize="small")


def _shade_states(axes: Any, s: np.ndarray, phase_names: Sequence[str]) -> None:
    """Shade the armed wait, each phase (named on top) and the stop ramp and after (hatched)."""
    t = s["t_s"]
    ax_f = axes[0]
    armed = np.flatnonzero(s["state"] == State.ARMED)
    if armed.size:  # the armed wait is not the first phase, whatever its phase index says
        t_a0, t_a1 = float(t[armed[0]]), float(t[armed[-1]])
        for ax in axes:
            ax.axvspan(t_a0, t_a1, color="0.6", alpha=0.15, lw=0)
        ax_f.text((t_a0 + t_a1) / 2, 1.01, "armed", transform=ax_f.get_xaxis_transform(),
                  ha="center", va="bottom", fontsize="small", color="0.3")
    tracked = s["state"] != State.ARMED
    spans = _phase_spans(s["phase"][tracked], t[tracked]) if tracked.any() else []
    for k, (idx, t0, t1) in enumerate(spans):
        name = phase_names[idx] if idx < len(phase_names) else f"phase{idx}"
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


def plot_overlay(runs: list[tuple[np.ndarray, str]], out: str | Path, *, title: str, dpi: int = 120,
                 force: bool = False, inputs: Sequence[str | Path | None] = ()) -> None:
    """Force, force error and position of several runs on one figure (their running samples).

    The first run's references are drawn dashed. Used by ``replay resimulate --plot`` and
    ``replay compare --plot``.

    Raises
    ------
    PlotUnavailableError
        matplotlib is not installed.
    RecordingError
        The PNG cannot be written.
    """
    from puncture_rt.analysis.metrics import running_samples

    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9.0, 7.5), constrained_layout=True)
    try:
        ax_f, ax_e, ax_x = axes
        for k, (s, label) in enumerate(runs):
            r = running_samples(s)
            style = ("C0", "C3", "C2", "C4")[k % 4]
            ax_f.plot(r["t_s"], r["f_un"], style, lw=0.8, label=label)
            ax_e.plot(r["t_s"], r["f_un"] - r["f_ref_un"], style, lw=0.8, label=label)
            ax_x.plot(r["t_s"], r["x_um"], style, lw=0.8, label=label)
        r0 = running_samples(runs[0][0])
        ax_f.plot(r0["t_s"], r0["f_ref_un"], "k--", lw=1.0, label="$f_d$")
        ax_x.plot(r0["t_s"], r0["x_ref_um"], "k--", lw=1.0, label="$x_d$")
        ax_f.set_ylabel("force (µN)")
        ax_e.set_ylabel("$e_f$ (µN)")
        ax_x.set_ylabel("position (µm)")
        ax_x.set_xlabel("time (s)")
        for ax in axes:
            ax.grid(True, lw=0.3)
            ax.legend(loc="upper right", fontsize="small")
        fig.suptitle(title)
        save_figure(fig, out, dpi=dpi, force=force, inputs=inputs)
    finally:
        plt.close(fig)

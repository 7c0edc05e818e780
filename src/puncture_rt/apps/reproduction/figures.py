"""The PNG figures of docs/reproduction.md, in the style of the paper's Figs. 4–7, 9 and 10.

Each figure is drawn from the decimated traces (1 ms) of the seed-0 runs. Needs
matplotlib (the ``plot`` extra).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.config import laws
from puncture_rt.core.output import save_figure
from puncture_rt.apps.reproduction import sessions
from puncture_rt.apps.reproduction.jobs import RIGS, JobResult
from puncture_rt.apps.reproduction.report import RIG_TITLE

def _color(controller: str) -> str | None:
    """The law's colour in the figures (config.laws: ``Law.color``; None: matplotlib's next)."""
    return laws.get(controller).color or None


def _traces(results: list[JobResult], figure: str, **labels: Any) -> dict[tuple[str, str], JobResult]:
    """Seed-0 traces of one figure, by (rig, controller)."""
    out = {}
    for r in results:
        j = r.job
        if j.figure == figure and r.trace is not None and j.seed == 0 and all(j.label(k) == v
                                                                                for k, v in labels.items()):
            out[(j.rig, j.controller)] = r
    return out


def _window(t: np.ndarray, ref: np.ndarray, *, peak: bool, half_s: float = 0.25) -> tuple[float, float]:
    """A window around the reference's trough or peak in the middle of the run."""
    mid = (t > t[-1] * 0.25) & (t < t[-1] * 0.85)
    i = np.flatnonzero(mid)[np.argmax(ref[mid]) if peak else np.argmin(ref[mid])]
    return float(t[i] - half_s), float(t[i] + half_s)


def _label(r: JobResult) -> str:
    return r.job.controller + (f" ({r.fault})" if r.fault else "")


def _panels(col: Any, ref: dict[str, np.ndarray], curves: list[tuple[dict[str, np.ndarray], dict[str, Any]]],
            title: str) -> None:
    """One column of a Fig. 5/6/8 style figure: (a) tracking, (b) error, (c) trough, (d) peak."""
    t = ref["t_s"]
    a, b, c, d = col
    a.plot(t, ref["f_ref_un"], "k--", lw=1.2, label="desired")
    for s, kw in curves:
        a.plot(s["t_s"], s["f_un"], **kw)
        b.plot(s["t_s"], s["f_un"] - s["f_ref_un"], **kw)
        c.plot(s["t_s"], s["f_un"], **kw)
        d.plot(s["t_s"], s["f_un"], **kw)
    for ax, peak in ((c, False), (d, True)):
        ax.plot(t, ref["f_ref_un"], "k--", lw=1.2)
        lo, hi = _window(t, ref["f_ref_un"], peak=peak)
        sel = (t >= lo) & (t <= hi)
        ax.set_xlim(lo, hi)
        yr = ref["f_ref_un"][sel]
        ax.set_ylim(yr.min() - 60, yr.max() + 60)
    a.set_title(title, fontsize=9)
    a.set_ylabel("(a) force (µN)")
    b.set_ylabel("(b) error (µN)")
    b.set_ylim(-150, 150)
    c.set_ylabel("(c) trough (µN)")
    d.set_ylabel("(d) peak (µN)")
    d.set_xlabel("t (s)")
    a.legend(fontsize=7, loc="upper right")


def _force_figure(results: list[JobResult], traj: str, path: Path, title: str) -> bool:
    import matplotlib.pyplot as plt

    tr = _traces(results, "table1", trajectory=traj, gains="paper")
    if not tr:
        return False
    fig, axes = plt.subplots(4, len(RIGS), figsize=(6.5 * len(RIGS), 11), squeeze=False, constrained_layout=True)
    for col, rig in enumerate(RIGS):
        runs = [tr[k] for k in sorted(tr) if k[0] == rig]
        if not runs or runs[0].trace is None:
            continue
        # the longest trace: a run the supervisor stopped early would put the zoom windows of
        # (c) and (d) on its first few hundred ms (issue 19: Fig. 6's stiff panels at -0.2 ... 0.3 s)
        ref = max(runs, key=lambda r: 0 if r.trace is None else len(r.trace["t_s"])).trace
        assert ref is not None
        curves = []
        for r in runs:
            assert r.trace is not None
            behind = r.fault is not None or r.job.controller == "tdic"  # chatter would hide the others
            curves.append((r.trace, {"color": _color(r.job.controller), "lw": 0.5 if behind else 0.8,
                                     "label": _label(r), "alpha": 0.35 if behind else 1.0,
                                     "zorder": 1 if behind else 2}))
        _panels(axes[:, col], ref, curves, f"{title}: {RIG_TITLE[rig]}")
    save_figure(fig, path, dpi=90, force=True)  # regenerated docs
    plt.close(fig)
    return True


_LOAD_COLORS = {"none": "tab:red", "increasing": "tab:orange", "constant": "tab:blue"}


def _fig8(results: list[JobResult], path: Path) -> bool:
    """Fig. 8: ARETDIC under no load, the increasing load and the constant load, both rigs."""
    import matplotlib.pyplot as plt

    runs = {(r.job.rig, r.job.label("load")): r for r in results
            if r.job.figure == "table2" and r.job.controller == "aretdic" and r.trace is not None and r.job.seed == 0}
    if not runs:
        return False
    fig, axes = plt.subplots(4, len(RIGS), figsize=(6.5 * len(RIGS), 11), squeeze=False, constrained_layout=True)
    for col, rig in enumerate(RIGS):
        mine = [(load, runs[(rig, load)]) for load in _LOAD_COLORS if (rig, load) in runs]
        if not mine or mine[0][1].trace is None:
            continue
        curves = []
        for load, r in mine:
            assert r.trace is not None
            name = "no load" if load == "none" else f"{load} load"
            curves.append((r.trace, {"color": _LOAD_COLORS[load], "lw": 0.8,
                                     "label": name + (f" ({r.fault})" if r.fault else "")}))
        _panels(axes[:, col], mine[0][1].trace, curves, f"Fig. 8 style, ARETDIC under load, cosine: {RIG_TITLE[rig]}")
    save_figure(fig, path, dpi=90, force=True)  # regenerated docs
    plt.close(fig)
    return True


def _position_figure(results: list[JobResult], path: Path) -> bool:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(13, 7), constrained_layout=True)
    any_ = False
    for col, traj in enumerate(("cosine", "compound")):
        tr = _traces(results, "table1", trajectory=traj, gains="paper")
        runs = [tr[k] for k in sorted(tr) if k[0] == "default"]
        if not runs:
            continue
        any_ = True
        ref = runs[0].trace
        assert ref is not None
        t = ref["t_s"]
        a, c = axes[:, col]
        for ax in (a, c):
            ax.plot(t, ref["x_ref_um"], "k--", lw=1.2, label="desired")
        for r in runs:
            s = r.trace
            assert s is not None
            kw = {"color": _color(r.job.controller), "lw": 0.8, "label": _label(r)}
            a.plot(s["t_s"], s["x_um"], **kw)
            c.plot(s["t_s"], s["x_um"], **kw)
        lo, hi = _window(t, ref["x_ref_um"], peak=True)
        c.set_xlim(lo, hi)
        a.set_title(f"{traj}: position during force control, {RIG_TITLE['default']}", fontsize=9)
        a.set_ylabel(f"({'a' if col == 0 else 'b'}) position (µm)")
        c.set_ylabel(f"({'c' if col == 0 else 'd'}) peak (µm)")
        c.set_xlabel("t (s)")
        a.legend(fontsize=7)
    if any_:
        save_figure(fig, path, dpi=90, force=True)  # regenerated docs
    plt.close(fig)
    return any_


def _fig4(results: list[JobResult], rep: dict[str, Any], path: Path) -> bool:
    import matplotlib.pyplot as plt

    pred = {(r["rig"], r["k_f"]): r["eq5_6"] for r in rep["fig4"]}
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), constrained_layout=True)
    any_ = False
    for col, kf in enumerate((1, 10000)):
        tr = _traces(results, "fig4", k_f=kf)
        runs = [tr[k] for k in sorted(tr) if k[0] == "default"]
        if not runs:
            continue
        any_ = True
        a, b = axes[:, col]
        for r in runs:
            s = r.trace
            assert s is not None
            kw = {"color": _color(r.job.controller), "lw": 0.9, "label": _label(r)}
            a.plot(s["t_s"], s["f_un"], **kw)
            b.plot(s["t_s"], s["x_um"], **kw)
        e = pred.get(("default", kf))
        if e:
            a.axhline(e["force_uN"], color="k", ls=":", label=f"eqs. 5–6: {e['force_uN']:.0f} µN")
            b.axhline(e["position_um"], color="k", ls=":", label=f"eqs. 5–6: {e['position_um']:.1f} µm")
        a.axhline(500.0, color="k", ls="--", lw=0.8, label="f_d = 500 µN")
        b.axhline(60.0, color="k", ls="--", lw=0.8, label="x_d = 60 µm")
        a.set_title(f"k_f = {kf}, {RIG_TITLE['default']}", fontsize=9)
        a.set_ylabel("force (µN)")
        b.set_ylabel("position (µm)")
        b.set_xlabel("t (s)")
        a.legend(fontsize=7)
        b.legend(fontsize=7)
    if any_:
        save_figure(fig, path, dpi=90, force=True)  # regenerated docs
    plt.close(fig)
    return any_


def _puncture(results: list[JobResult], path9: Path, path10: Path) -> bool:
    import matplotlib.pyplot as plt

    runs = {(r.job.label("transfer"), r.job.controller): r for r in results
            if r.job.figure == "puncture" and r.trace is not None and r.job.seed == 0 and r.job.rig == "default"}
    main = [runs[k] for k in (("bumpless", "aretdic"), ("carry", "aretdic")) if k in runs]
    if not main:
        return False
    style = {"bumpless": "-", "carry": ":"}
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(10, 9), constrained_layout=True, sharex=True)
    for r in main:
        s = r.trace
        assert s is not None
        ls = style[r.job.label("transfer")]
        lab = f"{_label(r)}, {r.job.label('transfer')}"
        a.plot(s["t_s"], s["k_f"], ls, lw=1.2, label=lab)
        b.plot(s["t_s"], s["f_un"], ls, lw=0.9, label=lab)
        c.plot(s["t_s"], s["x_um"], ls, lw=0.9, label=lab)
    s0 = main[0].trace
    assert s0 is not None
    pen = s0["phase"] == 0
    b.plot(s0["t_s"][pen], s0["f_ref_un"][pen], "k--", lw=1, label="desired (penetration)")
    for r in main:
        s = r.trace
        assert s is not None
        pos = s["phase"] >= 1
        c.plot(s["t_s"][pos], s["x_ref_um"][pos], "k--", lw=1,
               label=f"desired ({r.job.label('transfer')})")
    a.set_ylabel("(a) weight k_f")
    b.set_ylabel("(b) force (µN)")
    c.set_ylabel("(c) position (µm)")
    c.set_xlabel("t (s)")
    a.set_title(f"cell puncture, ARETDIC, {RIG_TITLE['default']}: with and without the bumpless transfer",
                fontsize=9)
    for ax in (a, b, c):
        ax.legend(fontsize=7)
    save_figure(fig, path9, dpi=90, force=True)  # regenerated docs
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(10, 9), constrained_layout=True)
    for r in main:
        s = r.trace
        assert s is not None
        ls = style[r.job.label("transfer")]
        lab = f"{_label(r)}, {r.job.label('transfer')}"
        pen, pos = s["phase"] == 0, s["phase"] >= 1
        axes[0].plot(s["t_s"][pen], (s["f_un"] - s["f_ref_un"])[pen], ls, lw=0.9, label=lab)
        axes[1].plot(s["t_s"][pos], (s["x_um"] - s["x_ref_um"])[pos], ls, lw=0.9, label=lab)
        inj = s["phase"] == 1
        axes[2].plot(s["t_s"][inj], (s["x_um"] - s["x_ref_um"])[inj], ls, lw=0.9, label=lab)
    t_sw = float(s0["t_s"][np.argmax(s0["phase"] == 1)])
    axes[2].set_xlim(t_sw - 0.01, t_sw + 0.3)
    axes[2].set_ylim(-3, 3)
    axes[0].set_ylabel("force error (µN), penetration")
    axes[1].set_ylabel("position error (µm), hold + retraction")
    axes[2].set_ylabel("position error (µm), first 0.3 s of the hold")
    axes[2].set_xlabel("t (s)")
    axes[0].set_title("cell puncture errors; the switch transient (bottom)", fontsize=9)
    for ax in axes:
        ax.axhline(0.0, color="k", lw=0.5)
        ax.legend(fontsize=7)
    save_figure(fig, path10, dpi=90, force=True)  # regenerated docs
    plt.close(fig)
    return True


def draw(results: list[JobResult], out_dir: Path, rep: dict[str, Any]) -> list[str]:
    """Draw every figure whose runs are in ``results``; returns the file names written."""
    import matplotlib

    matplotlib.use("Agg")
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    if _force_figure(results, "cosine", out_dir / "fig5-cosine.png", "Fig. 5 style, cosine"):
        written.append("fig5-cosine.png")
    if _force_figure(results, "compound", out_dir / "fig6-compound.png", "Fig. 6 style, compound"):
        written.append("fig6-compound.png")
    if _position_figure(results, out_dir / "fig7-position.png"):
        written.append("fig7-position.png")
    if _fig8(results, out_dir / "fig8-load.png"):
        written.append("fig8-load.png")
    if _fig4(results, rep, out_dir / "fig4-kf.png"):
        written.append("fig4-kf.png")
    if _puncture(results, out_dir / "fig9-puncture.png", out_dir / "fig10-errors.png"):
        written += ["fig9-puncture.png", "fig10-errors.png"]
    if sessions.figure(results, out_dir / "sessions.png"):
        written.append("sessions.png")
    return written

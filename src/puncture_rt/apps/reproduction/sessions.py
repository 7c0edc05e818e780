"""The session study (docs/session.md) inside ``reproduce``: every law for an hour, windowed.

One case is one lockstep run of a Table I config (``paper-cosine`` or ``paper-compound``;
the reference repeats for the whole run) on one rig variant, cut into windows
(:class:`~puncture_rt.analysis.metrics.WindowedMetrics`): per window the force RMSE and
MAX (µN), the chatter (V rms above 500 Hz), k̂ (µm/s²) and the share of limited ticks.
Only the windows are kept (``keep_samples=False``, no MCAP): an hour at 10 kHz is 36 M
samples, its windows 1800 rows. The cases go to the same process pool as the other jobs
(:func:`puncture_rt.apps.reproduction.driver.run_jobs`), longest first.

``scripts/session_study.py`` runs the same cases (:func:`run_case`) with more options
(the adaptation, the classic supervisor) for docs/session.md.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.apps.reproduction.jobs import Job, JobResult, load_job_config

#: the rig variants: the run file's rig, the 160 Hz stage, and the default rig with M̃ ×1.5 / ×0.5
VARIANTS = ("default", "stiff", "mtilde+50", "mtilde-50")
VARIANT_TITLE = {"default": "default rig (M̃/M = 0.41)", "stiff": "stiff rig (M̃/M = 1.06)",
                 "mtilde+50": "default rig, M̃ ×1.5 (M̃/M = 0.62)", "mtilde-50": "default rig, M̃ ×0.5 (M̃/M = 0.21)"}
TRAJECTORIES = ("cosine", "compound")
#: the paper's M̃, V·s²/µm (section IV-C)
M_TILDE_PAPER = 0.105e-5
#: default session length, s (the issue's hour) and window, s (one period of either trajectory)
SESSION_S = 3600.0
WINDOW_S = 2.0
#: switches the supervisor's session checks off (session_study.py ``--supervisor classic``)
CLASSIC = ("supervisor.saturation_share_max=1.0", "supervisor.chatter_max_V=1e9",
           "supervisor.force_error_max_uN=1e9", "supervisor.k_hat_max_um_s2=1e12")
#: the paper's ordering, best first
ORDER = ("aretdic", "aretdic_i", "artdic", "tdic")
#: columns of a case's window series
SERIES = ("t0_s", "force_rmse_uN", "force_max_uN", "chatter_V", "k_hat_max_um_s2", "limited_share")


def case_sets(variant: str, adaptation: str = "projection", supervisor: str = "default",
              extra: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The run-file overrides of one case: adaptation, no telemetry or recording, the M̃ variant."""
    sets = [f"gains.adaptation={adaptation}", "telemetry.enabled=false", "recording.enabled=false"]
    if variant == "mtilde+50":
        sets.append(f"gains.M_tilde={M_TILDE_PAPER * 1.5!r}")
    elif variant == "mtilde-50":
        sets.append(f"gains.M_tilde={M_TILDE_PAPER * 0.5!r}")
    if supervisor == "classic":
        sets.extend(CLASSIC)
    return (*sets, *extra)


def case_job(law: str, trajectory: str, variant: str, *, duration_s: float = SESSION_S, window_s: float = WINDOW_S,
             adaptation: str = "projection", supervisor: str = "default", seed: int = 0,
             extra: tuple[str, ...] = ()) -> Job:  # 8 parameters: one per axis of the study
    """The :class:`Job` of one session case (figure ``sessions``)."""
    return Job(figure="sessions", config=f"configs/paper-{trajectory}.toml", controller=law,
               rig="stiff" if variant == "stiff" else "default", seed=seed,
               labels=(("adaptation", adaptation), ("supervisor", supervisor), ("trajectory", trajectory),
                       ("variant", variant), ("window_s", window_s)),
               sets=case_sets(variant, adaptation, supervisor, extra), duration_s=duration_s)


def session_jobs(laws: list[str], *, duration_s: float = SESSION_S,
                 variants: tuple[str, ...] = VARIANTS) -> list[Job]:
    """Every law × both trajectories × ``variants``, one seed (a seed redraws only the sensor noise)."""
    return [case_job(law, tr, v, duration_s=duration_s) for v in variants for tr in TRAJECTORIES for law in laws]


def run_case(job: Job, root: Path) -> JobResult:
    """Run one session case in lockstep, keeping only its windows (``extra``: see :func:`case_summary`)."""
    from puncture_rt.analysis.metrics import WindowedMetrics
    from puncture_rt.run.clocks.lockstep import simulate

    t0, c0 = time.perf_counter(), time.process_time()
    cfg = load_job_config(job, root)
    wm = WindowedMetrics(float(job.label("window_s") or WINDOW_S), cfg.run.gains.dt_s)
    res = simulate(cfg, controller=job.controller, duration_s=job.duration_s, keep_samples=False, observe=wm.add)
    windows = wm.finish()
    fault = res.summary.fault
    series = np.array([[w.t0_s, w.force_rmse_uN, w.force_max_uN, w.chatter_V, w.k_hat_max_um_s2, w.limited_share]
                       for w in windows]).reshape(-1, len(SERIES))
    out = JobResult(job=job, fault=None if fault is None else fault.check, overall={}, phases={})
    out.extra["series"] = series
    out.extra["fault"] = None if fault is None else {"check": fault.check, "value": fault.value,
                                                     "limit": fault.limit, "t_s": fault.t_ns * 1e-9, "seq": fault.seq}
    out.extra["ran_s"] = fault.t_ns * 1e-9 if fault is not None else (windows[-1].t1_s if windows else 0.0)
    out.wall_s = time.perf_counter() - t0
    out.cpu_s = time.process_time() - c0
    return out


def _span(series: np.ndarray, window_s: float, t0_s: float, t1_s: float) -> dict[str, float] | None:
    """The windows inside [t0_s, t1_s] pooled (analysis.metrics.span's rules; equal-length windows)."""
    from puncture_rt.analysis.metrics import WindowMetrics, span

    n = max(1, round(window_s * 1e4))  # only the pooling weights: windows of one case are equally long
    ws = [WindowMetrics(t0_s=float(r[0]), t1_s=float(r[0] + window_s) - 1e-4, samples=n, force_rmse_uN=float(r[1]),
                        force_max_uN=float(r[2]), chatter_V=float(r[3]), k_hat_max_um_s2=float(r[4]),
                        k_hat_end_um_s2=float(r[4]), limited_share=float(r[5])) for r in series]
    w = span(ws, t0_s, t1_s)
    return None if w is None else {"force_rmse_uN": w.force_rmse_uN, "force_max_uN": w.force_max_uN,
                                   "chatter_V": w.chatter_V, "k_hat_max_um_s2": w.k_hat_max_um_s2}


def case_summary(r: JobResult) -> dict[str, Any]:
    """One case as JSON-ready data: Table I's 0–6 s, the first 60 s after it, the last 60 s, their ratios."""
    j = r.job
    T = float(j.duration_s or SESSION_S)
    w = float(j.label("window_s") or WINDOW_S)
    L = min(60.0, max(w, (T - 6.0) / 2.0))
    s = r.extra["series"]
    first, last = _span(s, w, 6.0, 6.0 + L), _span(s, w, T - L, T)
    return {"law": j.controller, "trajectory": j.label("trajectory"), "variant": j.label("variant"),
            "adaptation": j.label("adaptation"), "supervisor": j.label("supervisor"), "seed": j.seed,
            "duration_s": T, "window_s": w, "span_s": L, "fault": r.extra["fault"], "ran_s": r.extra["ran_s"],
            "table1_6s": _span(s, w, 0.0, 6.0), "first": first, "last": last,
            "ratio_rmse": None if not (first and last) else last["force_rmse_uN"] / first["force_rmse_uN"],
            "ratio_max": None if not (first and last) else last["force_max_uN"] / first["force_max_uN"],
            "k_hat_max_um_s2": float(np.max(s[:, 4])) if len(s) else None,
            "wall_s": r.wall_s, "cpu_s": r.cpu_s}


def _intervals(ok: np.ndarray, t: np.ndarray, dt: float) -> list[list[float]]:
    iv: list[list[float]] = []
    i, n = 0, len(ok)
    while i < n:
        if ok[i]:
            j = i
            while j + 1 < n and ok[j + 1]:
                j += 1
            iv.append([float(t[i]), float(t[j] + dt)])
            i = j + 1
        else:
            i += 1
    return iv


def ordering(cases: list[dict[str, Any]], series: list[np.ndarray], order: tuple[str, ...] = ORDER,
             keys: tuple[str, ...] = ("trajectory", "variant", "adaptation")) -> list[dict[str, Any]]:
    """Per group of ``keys``: the windows in which per-window force RMSE follows ``order``.

    Compared over the windows the long runs share (a law stopped by the supervisor counts as
    worse than any that runs). Returns the intervals [t0, t1] s where the order holds.
    """
    out: list[dict[str, Any]] = []
    groups = sorted({tuple(c[k] for k in keys) for c in cases})
    for g in groups:
        ser = {c["law"]: s for c, s in zip(cases, series) if tuple(c[k] for k in keys) == g and c["law"] in order}
        if set(ser) != set(order):
            continue
        runs = [ser[k] for k in order if len(ser[k])]
        if not runs:
            continue
        n = max(len(x) for x in runs)
        n = min(n, *(len(ser[k]) for k in order if len(ser[k]) >= 30))  # the windows the long runs share
        e = np.full((len(order), n), np.inf)
        for i, k in enumerate(order):
            m = min(n, len(ser[k]))
            if m:  # a run stopped before its first window has none: worse than any that ran
                e[i, :m] = np.asarray(ser[k])[:m, 1]
        t = next(ser[k] for k in order if len(ser[k]) >= n)[:n, 0]
        dt = float(t[1] - t[0]) if n > 1 else 0.0
        ok = np.all(e[:-1] < e[1:], axis=0)
        out.append({**dict(zip(keys, g)), "order": list(order), "holds_s": _intervals(ok, t, dt),
                    "share": float(ok.mean()), "compared_s": float(t[-1] + dt)})
    return out


def build(results: list[JobResult]) -> dict[str, Any]:
    """The report's ``sessions`` entry: every case, and where the paper's ordering holds."""
    rs = [r for r in results if r.job.figure == "sessions"]
    cases = [case_summary(r) for r in rs]
    series = [r.extra["series"] for r in rs]
    return {"cases": cases, "ordering": ordering(cases, series, keys=("trajectory", "variant")),
            "cpu_s": sum(r.cpu_s for r in rs), "sim_s": sum(c["ran_s"] for c in cases)}


def cell(w: dict[str, Any] | None) -> str:
    """One window's table cell: force RMSE / MAX (µN) / chatter (V), or — for none."""
    if w is None:
        return "—"
    return f"{w['force_rmse_uN']:.2f} / {w['force_max_uN']:.1f} / {w['chatter_V']:.2f}"


def case_cells(c: dict[str, Any]) -> tuple[str, str, str]:
    """A case summary's fault, last/first ratio and k̂ max cells (— where there is none)."""
    f = c["fault"]
    fault = "—" if f is None else f"{f['check']} at {f['t_s']:.4f} s"
    ratio = "—" if c["ratio_rmse"] is None else f"{c['ratio_rmse']:.2f}, {c['ratio_max']:.2f}"
    k = "—" if c["k_hat_max_um_s2"] is None else f"{c['k_hat_max_um_s2']:.3g}"
    return fault, ratio, k


def _dur(t_s: float) -> str:
    return f"{t_s / 3600.0:g} h" if t_s >= 3600.0 else f"{t_s:g} s"


def _budget(ses: dict[str, Any], T: float, n: int, workers: int) -> list[str]:
    """The issue's estimate, from this run's own lockstep speed (simulated s per CPU s)."""
    if not ses["cpu_s"] > 0:
        return []
    speed = ses["sim_s"] / ses["cpu_s"]
    nominal, actual = n * T / (speed * workers), ses["sim_s"] / (speed * workers)
    return [f"Budget (issue 23: the whole `reproduce` ≤ 5 min): at this run's {speed:.0f}× real time per core, "
            f"{n} runs × {_dur(T)} / ({speed:.0f} × {workers} workers) = {nominal:.0f} s if every run went the whole "
            f"session; the runs the supervisor stops in their first second leave {ses['sim_s']:.0f} simulated s, "
            f"{actual:.0f} s on {workers} workers. " + (
                "It fits in 5 min only because of those stops; a change that kept them running would need "
                "`--session-rig` to drop variants.\n" if nominal > 300.0 >= actual else
                "It fits in 5 min even without the stops.\n" if nominal <= 300.0 else
                "**It does not fit in 5 min** on this host; `--session-rig` drops variants.\n")]


def markdown(rep: dict[str, Any]) -> list[str]:
    """The *Sessions* section of docs/reproduction.md (empty without session cases)."""
    ses = rep.get("sessions")
    if not ses or not ses["cases"]:
        return []
    cases = ses["cases"]
    T = max(c["duration_s"] for c in cases)
    out = [f"## Sessions: every law for {_dur(T)} (docs/session.md)\n",
           f"Each law on both trajectories (the reference repeats), the paper's gains with the shipped bounded "
           f"adaptation (`gains.adaptation = \"projection\"`) and the default supervisor, on four rig variants; one "
           f"seed. Each run is cut into {cases[0]['window_s']:g} s windows and only the windows are kept (no "
           f"recording). {len(cases)} runs, {ses['sim_s']:.0f} simulated s under control, {ses['cpu_s']:.0f} s of "
           "CPU time. Cells: force RMSE / MAX (µN) / chatter (V rms above 500 Hz); \"first\" is the "
           f"{cases[0]['span_s']:g} s after Table I's 6 s, \"last\" the last {cases[0]['span_s']:g} s. A run the "
           "supervisor stopped has no spans; its fault is named.\n",
           *_budget(ses, T, len(cases), int(rep.get("workers") or 2)),
           "![sessions: force RMSE per window, every law and rig variant](figures/sessions.png)\n",
           "| rig | trajectory | law | 0–6 s | first | last | last/first RMSE, MAX | k̂ max (µm/s²) | fault |",
           "|---|---|---|---|---|---|---|---|---|"]
    for c in cases:
        fault, ratio, k = case_cells(c)
        out.append(f"| {c['variant']} | {c['trajectory']} | {c['law']} | {cell(c['table1_6s'])} | {cell(c['first'])} "
                   f"| {cell(c['last'])} | {ratio} | {k} | {fault} |")
    out.append("")
    if ses["ordering"]:
        out += ["The paper's ordering (" + " < ".join(o.upper() for o in ORDER) + ") by per-window force RMSE, "
                "per rig variant (a stopped law counts as worse than any that runs):\n",
                "| rig | trajectory | holds in | share of the windows compared |", "|---|---|---|---|"]
        for o in ses["ordering"]:
            iv = o["holds_s"]
            where = "never" if not iv else ", ".join(f"{a:g}–{b:g} s" for a, b in iv[:4]) + (
                f" and {len(iv) - 4} more" if len(iv) > 4 else "")
            out.append(f"| {o['variant']} | {o['trajectory']} | {where} | {100.0 * o['share']:.0f} % of "
                       f"{_dur(o['compared_s'])} |")
        out.append("")
    return out


def figure(results: list[JobResult], path: Path) -> bool:
    """Force RMSE per window, one panel per (trajectory, rig variant), one curve per law."""
    import matplotlib.pyplot as plt

    from puncture_rt.config import laws
    from puncture_rt.core.output import save_figure

    rs = [r for r in results if r.job.figure == "sessions" and len(r.extra.get("series", ()))]
    if not rs:
        return False
    variants = [v for v in VARIANTS if any(r.job.label("variant") == v for r in rs)]
    fig, axes = plt.subplots(len(TRAJECTORIES), len(variants), figsize=(3.2 * len(variants), 5.5),
                             sharex=True, sharey=True, squeeze=False)
    colours = {x.name: x.color or None for x in laws.laws()}
    for i, tr in enumerate(TRAJECTORIES):
        for k, v in enumerate(variants):
            ax = axes[i][k]
            for r in rs:
                if (r.job.label("trajectory"), r.job.label("variant")) == (tr, v):
                    s = r.extra["series"]
                    ax.semilogy(s[:, 0], np.maximum(s[:, 1], 1e-3), lw=0.7, color=colours.get(r.job.controller),
                                label=r.job.controller)
            stopped = [r.job.controller for r in results if r.job.figure == "sessions" and r.fault
                       and (r.job.label("trajectory"), r.job.label("variant")) == (tr, v)]
            if stopped:  # a run stopped in its first window has no curve: name it
                ax.text(0.02, 0.02, "stopped: " + ", ".join(stopped), transform=ax.transAxes, fontsize=6)
            ax.set_title(f"{tr}, {VARIANT_TITLE[v]}", fontsize=7)
            if k == 0:
                ax.set_ylabel("force RMSE per window (µN)", fontsize=7)
            if i == len(TRAJECTORIES) - 1:
                ax.set_xlabel("time (s)", fontsize=7)
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, path, dpi=90, force=True)  # regenerated docs
    plt.close(fig)
    return True


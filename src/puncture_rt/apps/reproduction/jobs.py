"""The lockstep runs behind docs/reproduction.md: what to run, and running one.

Every job is one shipped run file on one rig, with one controller and one seed. The
"stiff" rig of a job is the same rig file with the stage of ``hal/sim-stiff.toml``
(160 Hz) put in, so a loaded or embryo rig has a stiff twin too. Nothing here is tuned
to the paper: the runs use the shipped configs as they are, plus the gains patches in
``configs/tuned/`` for the tuned column when those files exist.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt.analysis.metrics import running_samples, summarize
from puncture_rt.analysis.spectrum import band_rms
from puncture_rt.config._base import apply_overrides, read_toml, validate
from puncture_rt.config.loading import LoadedConfig, merge_tables
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig

#: the figures a job can belong to
FIGURES = ("table1", "table2", "fig4", "puncture", "disturbances", "sessions")
#: the disturbance study (issue 19): each rig file switches one disturbance on (docs/sim.md)
DISTURBANCE_RIGS: dict[str, str | None] = {
    "none": None,
    "load constant": "hal/sim-load-constant.toml",
    "load increasing": "hal/sim-load-increasing.toml",
    "stage force": "hal/sim-dist-force.toml",
    "gain drift": "hal/sim-dist-drift.toml",
    "friction": "hal/sim-dist-friction.toml",
    "hysteresis wide": "hal/sim-hysteresis-wide.toml",
    "membrane soft": "hal/sim-membrane-soft.toml",
    "membrane stiff": "hal/sim-membrane-stiff.toml",
}
#: the keys a disturbance's magnitude scales (scripts/disturbance_study.py --scales); the others are
#: a kind of plant, not a magnitude
DISTURBANCE_MAGNITUDE: dict[str, tuple[str, ...]] = {
    "stage force": ("sim.disturbance.force_bias_uN", "sim.disturbance.force_amplitude_uN"),
    "gain drift": ("sim.disturbance.gain_drift_frac",),
    "friction": ("sim.disturbance.coulomb_friction_uN",),
}
#: fraction of a run skipped before the chatter is measured (the start transient)
_CHATTER_SKIP = 0.2
#: the two rigs every result is shown on
RIGS = ("default", "stiff")
#: one sample in TRACE_DECIMATION is kept for the plots (1 ms at 10 kHz)
TRACE_DECIMATION = 10
_TRACE_FIELDS = ("t_s", "x_um", "x_ref_um", "f_un", "f_ref_un", "u_v", "k_f", "phase")


@dataclass(frozen=True, slots=True)
class Job:
    """One lockstep run.

    Attributes
    ----------
    figure
        Which result it belongs to (:data:`FIGURES`).
    config
        Run file, relative to the repository root.
    controller
        Controller name.
    rig
        ``default`` (the run file's rig) or ``stiff`` (the same with the 160 Hz stage).
    seed
        Seed of the simulated rig's noise.
    labels
        What distinguishes the job inside its figure (trajectory, load, k_f, transfer,
        gains), as sorted (key, value) pairs.
    sets
        ``key.path=value`` overrides of the run file.
    rig_file
        Another rig file than the run file's (Table II loads), relative to the root.
    rig_sets
        ``key.path=value`` overrides of the rig file (a disturbance's magnitude).
    tuned
        Gains patch (``configs/tuned/<controller>.toml``) merged into ``[gains]`` and
        ``[impedance]``.
    trace
        Keep a decimated trace for the plots.
    steady_window_s
        Also report the mean force/position over the last this many seconds (Fig. 4).
    duration_s
        Run length, s (None: the scenario's).
    """

    figure: str
    config: str
    controller: str
    rig: str
    seed: int
    labels: tuple[tuple[str, Any], ...] = ()
    sets: tuple[str, ...] = ()
    rig_file: str | None = None
    rig_sets: tuple[str, ...] = ()
    tuned: str | None = None
    trace: bool = False
    steady_window_s: float | None = None
    duration_s: float | None = None

    def label(self, key: str) -> Any:
        """The value of one label (None if the job has none)."""
        return dict(self.labels).get(key)


@dataclass(slots=True)
class JobResult:
    """What one run measured (plain data, so it pickles across the process pool)."""

    job: Job
    fault: str | None
    overall: dict[str, Any]
    phases: dict[str, Any]
    steady: dict[str, float] | None = None
    trace: dict[str, np.ndarray] | None = None
    wall_s: float = 0.0
    cpu_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


def load_job_config(job: Job, root: Path) -> LoadedConfig:
    """The resolved config of a job: run file + overrides + tuned patch, its rig (+ stiff stage)."""
    run_path = root / job.config
    data = read_toml(run_path)
    apply_overrides(data, [f"seed={job.seed}", *job.sets], source=str(run_path))
    if job.tuned is not None:
        patch = read_toml(root / job.tuned)
        data = merge_tables(data, {k: patch[k] for k in ("gains", "impedance") if k in patch})
    run = validate(RunConfig, data, source=run_path)
    rig_path = root / job.rig_file if job.rig_file is not None else run.rig_path(run_path)
    rig_data = read_toml(rig_path) if rig_path is not None else {}
    rig_source = str(rig_path)
    if job.rig_sets:
        apply_overrides(rig_data, list(job.rig_sets), source=rig_source)
        rig_source += " + " + ", ".join(job.rig_sets)
    if job.rig == "stiff":
        stiff = read_toml(root / "hal" / "sim-stiff.toml")
        rig_data = merge_tables(rig_data, {"sim": {"stage": stiff["sim"]["stage"]}})
        rig_source += " + hal/sim-stiff.toml [sim.stage]"
    rig = validate(RigConfig, rig_data, source=rig_source)
    return LoadedConfig(run=run, rig=rig, run_source=str(run_path), rig_source=rig_source)


def run_job(job: Job, root: Path) -> JobResult:
    """Run one job in lockstep and measure it."""
    import time

    from puncture_rt.run.clocks.lockstep import simulate

    t0, c0 = time.perf_counter(), time.process_time()
    cfg = load_job_config(job, root)
    res = simulate(cfg, controller=job.controller, duration_s=job.duration_s)
    s = running_samples(res.samples)
    out = JobResult(job=job, fault=(res.summary["fault"] or {}).get("check"), overall=res.summary["overall"],
                    phases=res.summary["phases"])
    if job.steady_window_s and len(s):
        t = s["t_s"]
        w = s[t >= t[-1] - job.steady_window_s]
        block = summarize(w, res.phase_names)["overall"]
        out.steady = {"force_uN": float(np.mean(w["f_un"])), "position_um": float(np.mean(w["x_um"])),
                      "force_rmse_uN": block["force"]["rmse_uN"], "position_rmse_um": block["position"]["rmse_um"]}
    if len(s):
        # chatter: u above 500 Hz, beside every error (issue 19: a lead in error can be bought with chatter)
        out.extra["chatter_V"] = band_rms(s["u_v"], cfg.run.gains.dt_s)
    if job.trace and len(s):
        out.trace = {k: np.ascontiguousarray(s[k][::TRACE_DECIMATION]) for k in _TRACE_FIELDS}
    if len(s):  # every run: identical runs of two figures are run once (driver.run_jobs)
        u = s["u_v"][int(len(s) * _CHATTER_SKIP):]
        out.extra["chatter_V"] = band_rms(u, cfg.run.gains.dt_s)  # rms of u above CHATTER_HZ, V
    if job.figure == "puncture" and len(s):
        # the switch transient: the worst position error in the first 100 ms of the hold
        inj = s[s["phase"] == 1]
        if len(inj):
            first = inj[inj["t_s"] <= inj["t_s"][0] + 0.1]
            out.extra["switch_transient_um"] = float(np.max(np.abs(first["x_um"] - first["x_ref_um"])))
            out.extra["switch_t_s"] = float(inj["t_s"][0])
        sess = res.summary.session
        if sess is not None and sess.embryos:  # the retraction and its settle: analysis.session's final error
            e = sess.embryos[0]
            if e.retraction_final_error_um is not None:
                out.extra["retraction_final_error_um"] = e.retraction_final_error_um
            if e.settle_s is not None:
                out.extra["settle_s"] = e.settle_s
    out.wall_s = time.perf_counter() - t0
    out.cpu_s = time.process_time() - c0
    return out

"""Build the job list, run it over a local process pool, and write the report and figures."""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from puncture_rt.config import laws
from puncture_rt.core.errors import ConfigError
from puncture_rt.core.output import OutputError, folder_problem, write_text
from puncture_rt.apps.reproduction import sessions
from puncture_rt.apps.reproduction.jobs import DISTURBANCE_RIGS, FIGURES, RIGS, Job, JobResult, run_job

Progress = Callable[[int, int], None]
#: controllers of Table II and Fig. 4 (TDIC does not run with the paper's impedance; Table I shows it)
ROBUST_CONTROLLERS = ("aretdic", "aretdic_nozdot", "aretdic_i")
TRANSFERS = ("bumpless", "carry")
#: length of the extra k_f = 1 runs of Fig. 4, s
LONG_FIG4_S = 15.0


@dataclass(frozen=True, slots=True)
class ReproduceOptions:
    """What to reproduce and where.

    Attributes
    ----------
    root
        Repository root: where ``configs/``, ``hal/`` and ``docs/`` are.
    seeds
        Number of seeds (0 … seeds−1); results are mean ± sd over them.
    only
        A subset of :data:`~puncture_rt.apps.reproduction.jobs.FIGURES` (empty: all).
    workers
        Process-pool size (None: all cores).
    docs
        Folder for reproduction.md and figures/ (None: ``root/docs``).
    figures
        Draw the PNG figures (needs matplotlib).
    readme
        Update the demo-result block of ``root/README.md``.
    session_s
        Length of each session run, s (the study of docs/session.md: an hour).
    session_variants
        Rig variants of the session study (:data:`~puncture_rt.apps.reproduction.sessions.VARIANTS`).
    """

    root: Path
    seeds: int = 3
    only: tuple[str, ...] = ()
    workers: int | None = None
    docs: Path | None = None
    figures: bool = True
    readme: bool = True
    session_s: float = sessions.SESSION_S
    session_variants: tuple[str, ...] = sessions.VARIANTS


def _controllers() -> list[str]:
    """The laws the reproduction runs, from the registry (config.laws: ``Law.reproduction``)."""
    return [x.name for x in laws.reproduction_laws()]


def tuned_patches(root: Path) -> dict[str, str]:
    """``configs/tuned/<controller>.toml`` files that exist, by controller (paths relative to root)."""
    d = root / "configs" / "tuned"
    return {c: str((d / f"{c}.toml").relative_to(root)) for c in _controllers() if (d / f"{c}.toml").is_file()}


def docs_folder(opts: ReproduceOptions) -> Path:
    """The folder the report goes to, checked writable (OutputError) before any run: not after an hour of them."""
    docs = (opts.docs or opts.root.resolve() / "docs").resolve()
    for folder in (docs, docs / "figures"):
        why = folder_problem(folder)
        if why is not None:
            raise OutputError(path=folder, reason=why.reason)
    return docs


def build_jobs(opts: ReproduceOptions) -> list[Job]:
    """Every run the report needs; seed 0 of each result keeps a trace for the plots."""
    want = set(opts.only or FIGURES)
    seeds = range(opts.seeds)
    tuned = tuned_patches(opts.root)
    jobs: list[Job] = []
    for rig in RIGS:
        for seed in seeds:
            tr = seed == 0
            if "table1" in want:
                for traj in ("cosine", "compound"):
                    for c in _controllers():
                        jobs.append(Job("table1", f"configs/paper-{traj}.toml", c, rig, seed,
                                        (("gains", "paper"), ("trajectory", traj)), trace=tr))
                        if c in tuned:
                            jobs.append(Job("table1", f"configs/paper-{traj}.toml", c, rig, seed,
                                            (("gains", "tuned"), ("trajectory", traj)), tuned=tuned[c]))
            if "table2" in want:
                for load, rig_file in (("none", None), ("increasing", "hal/sim-load-increasing.toml"),
                                       ("constant", "hal/sim-load-constant.toml")):
                    for rc in ROBUST_CONTROLLERS:  # seed 0 keeps the trace of Fig. 8
                        jobs.append(Job("table2", "configs/paper-cosine.toml", rc, rig, seed, (("load", load),),
                                        rig_file=rig_file, trace=tr))
            if "disturbances" in want and rig == "default":
                # every law, the paper's gains, Table II's cosine: one disturbance at a time
                for dist, rig_file in DISTURBANCE_RIGS.items():
                    for c in _controllers():
                        jobs.append(Job("disturbances", "configs/paper-cosine.toml", c, rig, seed,
                                        (("disturbance", dist), ("scale", 1.0)), rig_file=rig_file))
            if "fig4" in want:
                for kf in (1, 10000):
                    for rc in ROBUST_CONTROLLERS:
                        jobs.append(Job("fig4", "configs/paper-step-kf.toml", rc, rig, seed,
                                        (("k_f", kf), ("length_s", 3.0)),
                                        sets=(f"impedance.k_f={kf}",), trace=tr, steady_window_s=1.0))
                if seed == 0:  # k_f = 1 is slow: one long run shows where it is heading
                    for rc in ("aretdic", "aretdic_i"):
                        jobs.append(Job("fig4", "configs/paper-step-kf.toml", rc, rig, seed,
                                        (("k_f", 1), ("length_s", LONG_FIG4_S)), sets=("impedance.k_f=1",),
                                        steady_window_s=1.0, duration_s=LONG_FIG4_S))
            if "puncture" in want:
                for transfer in TRANSFERS:
                    for c in _controllers():
                        jobs.append(Job("puncture", "configs/cell-puncture.toml", c, rig, seed,
                                        (("transfer", transfer),), sets=(f'scenario.transfer="{transfer}"',),
                                        trace=tr and c in ("aretdic", "aretdic_nozdot")))
    if "sessions" in want:  # one seed: a seed redraws only the sensor noise (docs/session.md)
        jobs += sessions.session_jobs(_controllers(), duration_s=opts.session_s, variants=opts.session_variants)
    return jobs


def _key(job: Job) -> tuple[Any, ...]:
    """Jobs that are the same run (Table II's no-load row is Table I's cosine row)."""
    return (job.config, job.controller, job.rig, job.seed, job.sets, job.rig_file, job.rig_sets, job.tuned,
            job.duration_s)


def run_jobs(jobs: list[Job], root: Path, *, workers: int | None = None,
             progress: Progress | None = None) -> list[JobResult]:
    """Run each distinct job once over a process pool; results in the order of ``jobs``."""
    unique: dict[tuple[Any, ...], Job] = {}
    for j in jobs:
        k = _key(j)
        prev = unique.get(k)
        unique[k] = j if prev is None else dataclasses.replace(
            prev, trace=prev.trace or j.trace, steady_window_s=prev.steady_window_s or j.steady_window_s)
    done: dict[tuple[Any, ...], JobResult] = {}
    # longest first (the hour-long sessions, then all but the short puncture runs), so that the
    # pool does not end on one long run
    order = sorted(unique.values(), key=lambda j: (j.figure != "sessions", j.figure == "puncture"))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futs = {pool.submit(sessions.run_case if j.figure == "sessions" else run_job, j, root): _key(j)
                for j in order}
        for n, fut in enumerate(as_completed(futs), 1):
            done[futs[fut]] = fut.result()
            if progress is not None:
                progress(n, len(futs))
    return [dataclasses.replace(done[_key(j)], job=j) for j in jobs]


def reproduce(opts: ReproduceOptions, *, progress: Progress | None = None) -> dict[str, Any]:
    """Run everything, write docs/reproduction.md (+ figures, README block); return the report as data.

    Raises
    ------
    ConfigError
        ``opts.root`` is not a puncture-rt checkout (no ``configs/paper-cosine.toml``), or an
        unknown figure is asked for.
    """
    from puncture_rt.apps.reproduction import report

    root = opts.root.resolve()
    if not (root / "configs" / "paper-cosine.toml").is_file():
        raise ConfigError(source=str(root), field="root",
                          rule="is not a puncture-rt checkout (no configs/paper-cosine.toml)")
    bad = [f for f in opts.only if f not in FIGURES]
    if bad:
        raise ConfigError(source="<options>", field="only", rule=f"unknown figure {bad[0]!r}; one of {FIGURES}")
    bad = [v for v in opts.session_variants if v not in sessions.VARIANTS]
    if bad:
        raise ConfigError(source="<options>", field="session_variants",
                          rule=f"unknown rig variant {bad[0]!r}; one of {sessions.VARIANTS}")
    docs = docs_folder(opts)
    jobs = build_jobs(dataclasses.replace(opts, root=root))
    t0 = time.perf_counter()
    results = run_jobs(jobs, root, workers=opts.workers, progress=progress)
    wall = time.perf_counter() - t0
    rep = report.build(results, seeds=opts.seeds, tuned=tuned_patches(root), root=root,
                       wall_s=wall, workers=opts.workers or os.cpu_count() or 1)
    rep["runs"] = len({_key(j) for j in jobs})
    rep["cpu_s"] = sum({_key(r.job): r.cpu_s for r in results}.values())
    docs.mkdir(parents=True, exist_ok=True)
    figs: list[str] = []
    if opts.figures:
        from puncture_rt.apps.reproduction import figures

        figs = figures.draw(results, docs / "figures", rep)
    rep["figures"] = figs
    # the report is regenerated on purpose (force), atomically
    write_text(docs / "reproduction.md", report.markdown(rep, figures_dir="figures"), force=True)
    if opts.readme and (root / "README.md").is_file() and rep.get("demo"):
        report.update_readme(root / "README.md", rep["demo"])
    return rep

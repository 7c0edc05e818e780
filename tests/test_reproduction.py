"""`puncture-rt reproduce`: the job list, the aggregation over seeds, the report and the README block."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from puncture_rt.core.errors import ConfigError
from puncture_rt.apps.reproduction import ReproduceOptions, reproduce
from puncture_rt.apps.reproduction.driver import build_jobs, run_jobs, tuned_patches
from puncture_rt.apps.reproduction.jobs import Job, JobResult, load_job_config
from puncture_rt.apps.reproduction.report import build, markdown, update_readme

ROOT = Path(__file__).resolve().parent.parent


def _result(job: Job, rmse: float, mx: float, fault: str | None = None) -> JobResult:
    block = {"force": {"rmse_uN": rmse, "max_uN": mx}, "position": {"rmse_um": 1.0, "max_um": 2.0}}
    return JobResult(job=job, fault=fault, overall=block, phases={"track": block})


def test_jobs_cover_both_rigs_every_seed_and_the_tuned_column(tmp_path: Path) -> None:
    jobs = build_jobs(ReproduceOptions(root=ROOT, seeds=3))
    for fig in ("table1", "table2", "fig4", "puncture"):
        mine = [j for j in jobs if j.figure == fig]
        assert {j.rig for j in mine} == {"default", "stiff"} and {j.seed for j in mine} == {0, 1, 2}
    t1 = [j for j in jobs if j.figure == "table1"]
    # the paper's gains for 5 controllers, plus each shipped configs/tuned/ patch, × 2 trajectories × 2 rigs × 3 seeds
    assert len([j for j in t1 if j.tuned is None]) == 2 * 5 * 2 * 3
    assert len([j for j in t1 if j.tuned]) == len(tuned_patches(ROOT)) * 2 * 2 * 3
    root = tmp_path / "repo"
    shutil.copytree(ROOT / "configs", root / "configs")
    shutil.copytree(ROOT / "hal", root / "hal")
    shutil.rmtree(root / "configs" / "tuned", ignore_errors=True)  # only the one patch below
    (root / "configs" / "tuned").mkdir()
    (root / "configs" / "tuned" / "aretdic.toml").write_text("[gains]\nM_tilde = 0.5e-6\n")
    assert tuned_patches(root) == {"aretdic": "configs/tuned/aretdic.toml"}
    tuned = [j for j in build_jobs(ReproduceOptions(root=root, seeds=1, only=("table1",))) if j.tuned]
    assert {(j.controller, j.label("gains")) for j in tuned} == {("aretdic", "tuned")} and len(tuned) == 4
    cfg = load_job_config(tuned[0], root)
    assert cfg.run.gains.M_tilde == 0.5e-6 and cfg.run.gains.k1 == 30.0  # merged, the rest kept


def test_stiff_job_puts_the_160hz_stage_into_the_named_rig() -> None:
    job = Job("table2", "configs/paper-cosine.toml", "aretdic", "stiff", 2, (("load", "constant"),),
              rig_file="hal/sim-load-constant.toml")
    cfg = load_job_config(job, ROOT)
    assert cfg.rig.sim is not None and cfg.rig.sim.stage.resonance_hz == 160.0
    assert cfg.rig.sim.load.kind.value == "constant" and cfg.run.seed == 2


def test_report_means_spreads_faults_and_reductions() -> None:
    res = []
    for seed, (a, t, i) in enumerate(((10.0, 50.0, 20.0), (12.0, 60.0, 22.0), (14.0, 70.0, 24.0))):
        for c, v in (("aretdic", a), ("tdic", t), ("aretdic_i", i)):
            job = Job("table1", "configs/paper-cosine.toml", c, "default", seed,
                      (("gains", "paper"), ("trajectory", "cosine")))
            res.append(_result(job, v, 2 * v, "force_limit" if c == "tdic" and seed == 1 else None))
    rep = build(res, seeds=3, tuned={}, root=ROOT, wall_s=1.0, workers=2)
    row = next(r for r in rep["table1"] if r["controller"] == "aretdic")
    assert row["rmse_uN"]["mean"] == pytest.approx(12.0) and row["rmse_uN"]["sd"] == pytest.approx(2.0)
    tdic = next(r for r in rep["table1"] if r["controller"] == "tdic")
    assert tdic["faults"] == {"force_limit": 1}
    red = next(r for r in rep["reductions"] if r["pair"] == "aretdic vs tdic")
    assert red["rmse_pct"] == pytest.approx(80.0) and red["faulted"] == ["tdic"]
    assert red["paper_pct"] == (81.83, 71.29)
    order = rep["ordering"][0]
    assert order["order"] == ["aretdic", "aretdic_i"] and order["faulted"] == ["tdic"]
    md = markdown(rep)
    assert "12.0 ± 2.0" in md and "force_limit 1/3" in md and "No tuned gains exist yet" in md
    assert "81.8 % / 71.3 %" in md and "TDIC with the paper's impedance" in md


def test_readme_block_is_rewritten_from_the_runs(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- demo-result: regenerated -->\nold text\n<!-- /demo-result -->\nrest\n")
    demo = {c: {"rmse_uN": v, "max_uN": 3 * v, "fault": None} for c, v in
            (("aretdic", 9.3), ("artdic", 19.1), ("aretdic_i", 17.5))}
    assert update_readme(readme, demo)
    text = readme.read_text()
    assert "9.30 µN RMSE" in text and "27.90 µN MAX" in text and "old text" not in text
    assert text.startswith("intro\n") and text.endswith("rest\n")


def test_bad_root_and_bad_figure_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a puncture-rt checkout"):
        reproduce(ReproduceOptions(root=tmp_path))
    with pytest.raises(ConfigError, match="unknown figure"):
        reproduce(ReproduceOptions(root=ROOT, only=("table9",)))
    cli = Path(sys.executable).parent / "puncture-rt"
    r = subprocess.run([str(cli), "reproduce", "--root", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "not a puncture-rt checkout" in r.stderr and "Traceback" not in r.stderr


def test_a_puncture_job_end_to_end() -> None:
    """One real run through the pool, the aggregation and the Markdown (seed 0, default rig)."""
    job = Job("puncture", "configs/cell-puncture.toml", "aretdic", "default", 0, (("transfer", "bumpless"),),
              sets=('scenario.transfer="bumpless"',), trace=True)
    [res] = run_jobs([job], ROOT, workers=1)
    assert res.fault is None and res.trace is not None and len(res.trace["t_s"]) > 1000
    rep = build([res], seeds=1, tuned={}, root=ROOT, wall_s=1.0, workers=1)
    row = rep["puncture"][0]
    assert row["injection_position_rmse_um"]["mean"] <= 1.0 and math.isfinite(row["switch_transient_um"]["mean"])
    assert "| default | aretdic | bumpless |" in markdown(rep)


def test_disturbance_jobs_run_every_law_on_every_disturbance_rig_and_scale_a_magnitude() -> None:
    from puncture_rt.apps.reproduction.jobs import DISTURBANCE_RIGS

    jobs = [j for j in build_jobs(ReproduceOptions(root=ROOT, seeds=2, only=("disturbances",)))]
    assert {j.rig for j in jobs} == {"default"} and {j.seed for j in jobs} == {0, 1}
    assert {(j.label("disturbance"), j.rig_file) for j in jobs} == set(DISTURBANCE_RIGS.items())
    assert len(jobs) == len(DISTURBANCE_RIGS) * 5 * 2
    force = next(j for j in jobs if j.label("disturbance") == "stage force")
    cfg = load_job_config(Job(**{**{f: getattr(force, f) for f in force.__slots__},  # type: ignore[attr-defined]
                                 "rig_sets": ("sim.disturbance.force_bias_uN=123.0",)}), ROOT)
    assert cfg.rig.sim is not None and cfg.rig.sim.disturbance.force_bias_uN == 123.0
    assert cfg.rig.sim.disturbance.force_amplitude_uN == 5000.0  # the rest of the rig file kept


def test_report_has_the_disturbance_table_and_fig8(tmp_path: Path) -> None:
    import numpy as np

    from puncture_rt.apps.reproduction import figures

    res = []
    t = np.linspace(0.0, 6.0, 601)
    f_ref = 250.0 - 250.0 * np.cos(2 * np.pi * t / 3.0)
    for load, err in (("none", 1.0), ("increasing", 2.0), ("constant", 3.0)):
        job = Job("table2", "configs/paper-cosine.toml", "aretdic", "default", 0, (("load", load),), trace=True)
        r = _result(job, 10.0 * err, 30.0 * err)
        r.trace = {"t_s": t, "f_ref_un": f_ref, "f_un": f_ref + err * np.sin(50 * t)}
        res.append(r)
    for dist, v in (("none", 10.0), ("membrane soft", 30.0)):
        r = _result(Job("disturbances", "configs/paper-cosine.toml", "aretdic", "default", 0,
                        (("disturbance", dist), ("scale", 1.0))), v, 3 * v)
        r.extra["chatter_V"] = v / 10.0
        res.append(r)
    rep = build(res, seeds=1, tuned={}, root=ROOT, wall_s=1.0, workers=1)
    md = markdown(rep)
    assert "## Disturbances that tell the laws apart" in md and "(×3.00; 3.00 V)" in md
    assert "`hal/sim-membrane-soft.toml`" in md and "figures/fig8-load.png" in md
    assert "fig8-load.png" in figures.draw(res, tmp_path, rep) and (tmp_path / "fig8-load.png").stat().st_size > 0


def test_session_jobs_cover_every_law_trajectory_and_variant_for_an_hour() -> None:
    from puncture_rt.apps.reproduction import sessions

    jobs = [j for j in build_jobs(ReproduceOptions(root=ROOT, seeds=3)) if j.figure == "sessions"]
    laws = {j.controller for j in build_jobs(ReproduceOptions(root=ROOT, seeds=1, only=("table1",)))}
    assert {(j.controller, j.label("trajectory"), j.label("variant")) for j in jobs} == {
        (c, t, v) for c in laws for t in sessions.TRAJECTORIES for v in sessions.VARIANTS}
    assert len(jobs) == len(laws) * 2 * 4 and {j.seed for j in jobs} == {0} and {j.duration_s for j in jobs} == {3600.0}
    half = next(j for j in jobs if j.label("variant") == "mtilde-50")
    cfg = load_job_config(half, ROOT)
    assert cfg.run.gains.M_tilde == pytest.approx(0.5 * sessions.M_TILDE_PAPER)
    assert cfg.run.gains.adaptation.value == "projection" and not cfg.run.telemetry.enabled
    stiff = next(j for j in jobs if j.label("variant") == "stiff")
    assert load_job_config(stiff, ROOT).rig.sim.stage.resonance_hz == 160.0  # type: ignore[union-attr]
    short = build_jobs(ReproduceOptions(root=ROOT, only=("sessions",), session_s=120.0, session_variants=("stiff",)))
    assert {j.duration_s for j in short} == {120.0} and {j.label("variant") for j in short} == {"stiff"}
    with pytest.raises(ConfigError, match="rig variant"):
        reproduce(ReproduceOptions(root=ROOT, only=("sessions",), session_variants=("soft",)))


def test_a_session_keeps_only_its_windows_and_the_report_names_stops(tmp_path: Path) -> None:
    from puncture_rt.apps.reproduction import sessions

    ok = sessions.run_case(sessions.case_job("artdic", "cosine", "default", duration_s=12.0), ROOT)
    stopped = sessions.run_case(sessions.case_job("tdic", "cosine", "default", duration_s=12.0), ROOT)
    assert ok.extra["series"].shape == (6, len(sessions.SERIES)) and ok.trace is None and ok.fault is None
    assert stopped.fault == "chatter" and len(stopped.extra["series"]) == 0
    rep = {"sessions": sessions.build([ok, stopped])}
    case = rep["sessions"]["cases"][0]
    assert case["table1_6s"]["force_rmse_uN"] > case["last"]["force_rmse_uN"] > 0  # the error falls after 6 s
    assert case["ratio_rmse"] == pytest.approx(case["last"]["force_rmse_uN"] / case["first"]["force_rmse_uN"])
    md = "\n".join(sessions.markdown(rep))
    assert "| default | cosine | tdic | — | — | — | — | — | chatter at" in md and "figures/sessions.png" in md
    assert sessions.markdown({"sessions": {"cases": []}}) == []


def test_ordering_counts_a_stopped_law_as_worse_than_any_that_runs() -> None:
    import numpy as np

    from puncture_rt.apps.reproduction import sessions

    t = np.arange(40) * 2.0
    ser = {"aretdic": 1.0, "aretdic_i": 2.0, "artdic": 3.0}
    cases, series = [], []
    for law in sessions.ORDER:
        cases.append({"law": law, "trajectory": "cosine", "variant": "default"})
        s = np.zeros((0 if law == "tdic" else 40, 6))
        if law != "tdic":
            s[:, 0], s[:, 1] = t, ser[law]
            if law == "aretdic":
                s[20:, 1] = 5.0  # worse than the others from 40 s on
        series.append(s)
    (o,) = sessions.ordering(cases, series, keys=("trajectory", "variant"))
    assert o["holds_s"] == [[0.0, 40.0]] and o["share"] == pytest.approx(0.5)

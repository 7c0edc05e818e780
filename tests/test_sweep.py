"""The local process-pool runner: picklable tasks, typed outcomes, order and determinism."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest

from puncture_rt.analysis.spectrum import band_rms
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import RunConfig
from puncture_rt.apps.sweep.runner import (MAX_BATCH, LocalRunner, Outcome, Task, batches, run_batch, run_task,
                                      tasks_for)

RUN = RunConfig().model_dump(mode="json")
RIG = RigConfig().model_dump(mode="json")


def test_task_is_picklable_and_outcome_is_typed() -> None:
    t = Task(run=RUN, rig=RIG, patch={"gains.M_tilde": 4e-7}, seed=1, controller="aretdic_i", duration_s=0.2)
    t2 = pickle.loads(pickle.dumps(t))
    assert t2 == t
    o = run_task(t2)
    assert isinstance(o, Outcome) and o.ok and o.controller == "aretdic_i" and o.seed == 1
    assert math.isfinite(o.force_rmse_uN) and o.force_max_uN >= o.force_rmse_uN
    assert o.ran_s == pytest.approx(0.2, abs=2e-4)
    assert t2.resolved().run.gains.M_tilde == 4e-7


def test_invalid_candidate_is_an_error_outcome_not_an_exception() -> None:
    o = run_task(Task(run=RUN, rig=RIG, patch={"gains.rho": 1.5}, duration_s=0.1))
    assert not o.ok and o.error is not None and "gains.rho" in o.error


def test_pool_keeps_task_order_and_matches_in_process_runs() -> None:
    tasks = tasks_for(RUN, [("a", RIG)], [0, 1], {"gains.M_tilde": 3e-7}, controller="artdic", duration_s=0.15)
    tasks += tasks_for(RUN, [("b", RIG)], [0], {"gains.M_tilde": 5e-7}, controller="artdic", duration_s=0.15, key=1)
    seen: list[int] = []
    with LocalRunner(2) as pool:
        par = pool.map(tasks, seen.append)
    serial = LocalRunner(1).map(tasks)
    assert seen == [1, 2, 3]
    assert [(o.rig_source, o.seed, o.key) for o in par] == [("a", 0, 0), ("a", 1, 0), ("b", 0, 1)]
    assert [o.force_rmse_uN for o in par] == [o.force_rmse_uN for o in serial]  # deterministic per seed


@pytest.mark.parametrize("n", [0, 1, 3, 8, 9, 100, 1000])
@pytest.mark.parametrize("workers", [1, 2, 5])
def test_batches_cover_every_task_once_in_order(n: int, workers: int) -> None:
    b = batches(n, workers)
    assert [i for r in b for i in r] == list(range(n))
    assert all(1 <= len(r) <= MAX_BATCH for r in b)
    assert n < 4 * workers or len(b) >= min(4 * workers, n // MAX_BATCH)  # several batches per worker
    sizes = [len(r) for r in b]
    assert sizes == sorted(sizes, reverse=True) and (n == 0 or sizes[-1] == 1)  # shrinking: no long last batch
    assert len(b) <= max(n // MAX_BATCH, 0) + 4 * workers * (2 + math.ceil(math.log(max(n, 2))))  # few round trips


def test_batched_pool_equals_serial_runs() -> None:
    tasks = tasks_for(RUN, [("a", RIG)], range(9), {}, controller="artdic", duration_s=0.02)
    assert len(batches(len(tasks), 2)) < len(tasks)  # the pool really sends batches of several tasks
    seen: list[int] = []
    with LocalRunner(2) as pool:
        par = pool.map(tasks, seen.append)
        again = pool.map(tasks[:3])  # the same warm workers, a second call
    serial = LocalRunner(1).map(tasks)
    assert seen == list(range(1, 10))
    assert [dataclasses.replace(o, wall_s=0.0) for o in par] == [dataclasses.replace(o, wall_s=0.0) for o in serial]
    assert [o.force_rmse_uN for o in again] == [o.force_rmse_uN for o in serial[:3]]


def test_batch_shares_a_rig_but_a_bad_rig_patch_is_still_that_task_s_error() -> None:
    good = Task(run=RUN, rig=RIG, seed=1, controller="artdic", duration_s=0.02)
    bad = dataclasses.replace(good, rig_patch={"sim.stage.resonance_hz": -5.0})
    other = dataclasses.replace(good, seed=2, rig_patch={"sim.stage.resonance_hz": 110.0})
    batch = run_batch([good, bad, other, good])
    assert [o.error is None for o in batch] == [True, False, True, True]
    assert batch[1].error is not None and "resonance_hz" in batch[1].error
    alone = [run_task(t) for t in (good, bad, other, good)]
    assert [(o.force_rmse_uN, o.error) for o in batch] == [(o.force_rmse_uN, o.error) for o in alone]
    assert batch[2].force_rmse_uN != batch[0].force_rmse_uN  # the patched rig was not shared


def test_band_rms_counts_only_content_above_the_cutoff() -> None:
    dt = 1e-4
    t = np.arange(20000) * dt
    hi = 2.0 * np.sin(2 * np.pi * 1000 * t)
    lo = 50.0 * np.sin(2 * np.pi * 5 * t)
    assert band_rms(hi, dt) == pytest.approx(2.0 / math.sqrt(2), rel=1e-3)
    assert band_rms(lo, dt) < 1e-6
    assert band_rms(hi + lo, dt) == pytest.approx(2.0 / math.sqrt(2), rel=1e-3)


def test_outcome_measures_equal_those_of_the_kept_samples() -> None:
    """The runner keeps no samples (it reduces blocks as simulate makes them); its numbers must
    equal the metrics and the chattering computed afterwards from all the samples of the same run."""
    from puncture_rt.analysis.metrics import running_samples, summarize
    from puncture_rt.run.clocks.lockstep import simulate
    from puncture_rt.apps.sweep.runner import TRANSIENT_FRACTION, measure

    t = Task(run=RUN, rig=RIG, seed=3, controller="aretdic", duration_s=0.6)  # > one 4096-sample block
    o = run_task(t)
    cfg = t.resolved()
    res = simulate(cfg, duration_s=0.6)
    dt = cfg.run.gains.dt_s
    overall = summarize(res.samples, res.phase_names)["overall"]
    s = running_samples(res.samples)
    assert len(s) == overall["samples"] > 4096 and o.ran_s == len(s) * dt
    assert o.force_rmse_uN == overall["force"]["rmse_uN"] and o.force_max_uN == overall["force"]["max_uN"]
    assert o.position_rmse_um == overall["position"]["rmse_um"]
    assert o.u_hf_rms_V == band_rms(s["u_v"][int(len(s) * TRANSIENT_FRACTION):], dt) > 0.0
    assert (o.force_rmse_uN, o.force_max_uN, o.position_rmse_um, o.u_hf_rms_V, o.ran_s) == measure(res.samples, dt)
    assert o.m_tilde == cfg.run.gains.M_tilde


def test_seed_siblings_share_a_validated_run_but_not_its_seed() -> None:
    """run_batch validates a run once per patch; a sibling's seed is still validated, and used."""
    a = Task(run=RUN, rig=RIG, seed=1, controller="artdic", duration_s=0.02)
    b = dataclasses.replace(a, seed=2)
    neg = dataclasses.replace(a, seed=-1)
    batch = run_batch([a, b, neg])
    assert [o.seed for o in batch[:2]] == [1, 2] and batch[0].force_rmse_uN != batch[1].force_rmse_uN
    assert batch[2].error is not None and "seed" in batch[2].error
    assert [dataclasses.replace(o, wall_s=0.0) for o in batch] == \
        [dataclasses.replace(run_task(t), wall_s=0.0) for t in (a, b, neg)]

"""A small sweep on a local Ray instance that the test starts and stops: rows equal the process pool's."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from puncture_rt.apps.sweep.engine import run_sweep
from puncture_rt.apps.sweep.plan import plan
from puncture_rt.apps.sweep.runner import LocalRunner

ray = pytest.importorskip("ray", reason="ray is not installed (the optional extra 'ray'); "
                                        "pip install 'puncture-rt[ray]' to run this test")

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_ray_rows_equal_process_pool_rows(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from puncture_rt.apps.sweep.ray_runner import RayRunner

    monkeypatch.delenv("RAY_ADDRESS", raising=False)   # a fresh local instance, never someone's cluster
    spec = tmp_path / "s.toml"
    spec.write_text(f'run = "{ROOT / "configs" / "paper-cosine.toml"}"\n'
                    'controllers = ["aretdic", "tdic"]\nduration_s = 0.05\nseeds = [0, 3]\n'
                    'sampling = "lhs"\nsamples = 2\n'
                    '[params."rig.sim.environment.k_e"]\nmin = 0.3\nmax = 0.8\n'
                    '[params."gains.M_tilde_over_M"]\nmin = 0.4\nmax = 1.0\n')
    p = plan(spec)
    with LocalRunner(2) as pool:
        local = run_sweep(p, pool)
    assert not ray.is_initialized()
    many = list(p.tasks) * 3                             # 24 tasks: batches of 3 on 2 CPUs
    with LocalRunner(2) as pool:
        local_many = pool.map(many)
    seen: list[int] = []
    with RayRunner(workers=2) as rr:
        assert ray.is_initialized()
        remote = run_sweep(p, rr, progress=seen.append)
        sent: list[int] = []
        real = rr._remote

        class Counting:                                  # how many tasks each Ray task carried
            def remote(self, batch: list[Any]) -> Any:
                sent.append(len(batch))
                return real.remote(batch)

        rr._remote = Counting()
        remote_many = rr.map(many)
    assert sum(sent) == len(many) and len(sent) < len(many)   # batches, not one Ray task per run

    def timeless(outcomes: list[Any]) -> list[str]:
        return [repr(dataclasses.replace(o, wall_s=0.0)) for o in outcomes]

    assert timeless(remote_many) == timeless(local_many)
    assert not ray.is_initialized()                     # the runner stopped what it started
    assert remote.engine == "ray" and local.engine == "local"
    assert seen == list(range(1, len(p.tasks) + 1))
    assert len(remote.rows) == len(p.tasks) == 8
    assert [repr(r) for r in remote.rows] == [repr(r) for r in local.rows]   # NaN-aware equality
    assert remote.rows[0].keys() == local.rows[0].keys()

"""The robust tune on a local Ray of 2 workers gives the process pool's result (issue 23 item 3)."""

from __future__ import annotations

from pathlib import Path

import pytest

from puncture_rt.apps.sweep.runner import LocalRunner, Runner
from puncture_rt.apps.tuning.robust import robust_evaluator, robust_tune
from puncture_rt.apps.tuning.robust_spec import load_robust_spec
from puncture_rt.config.loading import resolve

ray = pytest.importorskip("ray", reason="ray is not installed (the optional extra 'ray'); "
                                        "pip install 'puncture-rt[ray]' to run this test")

ROOT = Path(__file__).resolve().parents[1]


def _tune(runner: Runner, spec_path: Path) -> dict[str, object]:
    cfg = resolve(ROOT / "configs" / "paper-cosine.toml")
    spec = load_robust_spec(spec_path)
    ev, held = robust_evaluator(cfg, spec, controller="aretdic_i", runner=runner, traj_dir=spec_path.parent,
                                loads_dir=spec_path.parent)
    return robust_tune(cfg, ev, held, controller="aretdic_i", spec=spec, budget=5).to_dict()


@pytest.mark.slow
def test_robust_tune_on_ray_equals_the_process_pool(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from puncture_rt.apps.sweep.ray_runner import RayRunner

    monkeypatch.delenv("RAY_ADDRESS", raising=False)   # a fresh local instance, never someone's cluster
    spec = tmp_path / "spec.toml"
    spec.write_text("plants = 2\nheld_out = 1\nwindow_s = 0.2\n"
                    f'trajectories = ["{ROOT / "configs" / "paper-cosine.toml"}", '
                    f'"{ROOT / "configs" / "paper-compound.toml"}"]\n'
                    f'[plant_set]\nloads = ["{ROOT / "hal" / "sim.toml"}", "{ROOT / "hal" / "sim-dist-force.toml"}"]\n')
    with LocalRunner(2) as pool:
        local = _tune(pool, spec)
    with RayRunner(workers=2) as rr:
        assert rr.workers == 2
        remote = _tune(rr, spec)
    assert not ray.is_initialized()
    assert local["candidates"] == 5 and remote == local

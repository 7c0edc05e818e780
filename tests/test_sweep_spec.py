"""Sweep files: the schema, grid / random / Latin-hypercube points, and the tasks they make."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pytest

from puncture_rt.core.errors import ConfigError
from puncture_rt.apps.sweep.engine import run_sweep
from puncture_rt.apps.sweep.plan import plan
from puncture_rt.apps.sweep.runner import Outcome, Progress, Task, run_task
from puncture_rt.apps.sweep.spec import Axis, Sampling, SweepSpec, load_spec, split_point

ROOT = Path(__file__).resolve().parents[1]
RUN = str(ROOT / "configs" / "paper-cosine.toml")


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(f'run = "{RUN}"\n' + body)
    return p


def test_grid_is_every_combination_in_spec_order() -> None:
    s = SweepSpec(run="x.toml", params={"gains.k1": Axis(values=[1.0, 2.0]),
                                        "rig.sim.stage.resonance_hz": Axis(min=100.0, max=400.0, steps=3,
                                                                           scale="log")})
    pts = s.points()
    assert len(pts) == 6
    assert [p["gains.k1"] for p in pts] == [1.0, 1.0, 1.0, 2.0, 2.0, 2.0]
    assert [p["rig.sim.stage.resonance_hz"] for p in pts[:3]] == pytest.approx([100.0, 200.0, 400.0])


@pytest.mark.parametrize("sampling", [Sampling.RANDOM, Sampling.LHS])
def test_draws_are_in_range_and_reproducible(sampling: Sampling) -> None:
    s = SweepSpec(run="x.toml", sampling=sampling, samples=40, sampler_seed=3,
                  params={"gains.k1": Axis(min=1.0, max=3.0), "rig.sim.load.kind": Axis(values=["none", "constant"])})
    pts = s.points()
    assert pts == s.points() and len(pts) == 40
    assert all(1.0 <= p["gains.k1"] < 3.0 for p in pts)
    assert {p["rig.sim.load.kind"] for p in pts} == {"none", "constant"}
    other = s.model_copy(update={"sampler_seed": 4}).points()
    assert other != pts


def test_latin_hypercube_puts_one_point_in_every_stratum() -> None:
    n = 25
    s = SweepSpec(run="x.toml", sampling="lhs", samples=n,
                  params={"a.x": Axis(min=0.0, max=1.0), "a.y": Axis(min=10.0, max=20.0)})
    pts = s.points()
    assert sorted(int(p["a.x"] * n) for p in pts) == list(range(n))
    assert sorted(int((p["a.y"] - 10.0) / 10.0 * n) for p in pts) == list(range(n))


def test_split_point_routes_run_rig_and_ratio_keys() -> None:
    run, rig, ratio = split_point({"gains.k1": 2.0, "rig.sim.environment.k_e": 0.7, "gains.M_tilde_over_M": 0.5})
    assert run == {"gains.k1": 2.0} and rig == {"sim.environment.k_e": 0.7} and ratio == 0.5


@pytest.mark.parametrize(("body", "field"), [
    ('sampling = "lhs"\n[params."gains.k1"]\nmin = 1.0\nmax = 2.0\n', "needs samples"),
    ('[params."gains.k1"]\nmin = 1.0\nmax = 2.0\n', "needs steps"),
    ('[params."gains.k1"]\nmin = 2.0\nmax = 1.0\nsteps = 2\n', "min must be below max"),
    ('[params."gains.k1"]\nvalues = [1.0]\nmin = 1.0\n', "not both"),
    ('[params."gains.k1"]\nvalue = [1.0]\n', "params.gains.k1.value: unknown key"),
    ('frobnicate = 1\n', "frobnicate: unknown key"),
    ('controllers = ["pd_x"]\n', "controllers[0]"),
    ('[params.seed]\nvalues = [1]\n', "set by 'seeds'"),
])
def test_bad_specs_are_one_line_config_errors(tmp_path: Path, body: str, field: str) -> None:
    with pytest.raises(ConfigError) as ei:
        load_spec(_write(tmp_path, body))
    msg = str(ei.value)
    assert "\n" not in msg and str(tmp_path / "s.toml") in msg and field in msg


@pytest.mark.parametrize(("body", "field"), [
    ('[params."gains.rho"]\nvalues = [0.5, 1.5]\n', "params.gains.rho: value 1.5"),
    ('[params."gains.nonsense"]\nvalues = [1.0]\n', "params.gains.nonsense"),
    ('[params."rig.sim.stage.resonance_hz"]\nvalues = [-1.0]\n', "params.rig.sim.stage.resonance_hz"),
    ('[params."rig.sim.load.kind"]\nvalues = ["heavy"]\n', "params.rig.sim.load.kind"),
    ('[params."gains.M_tilde_over_M"]\nvalues = [0.0]\n', "must be > 0"),
    ('max_runs = 3\n[params."gains.k1"]\nvalues = [1.0, 2.0, 3.0, 4.0]\n', "max_runs"),
])
def test_swept_values_are_checked_against_the_schema_up_front(tmp_path: Path, body: str, field: str) -> None:
    with pytest.raises(ConfigError) as ei:
        plan(_write(tmp_path, body))
    assert field in str(ei.value) and "\n" not in str(ei.value)


def test_missing_run_file_names_it(tmp_path: Path) -> None:
    p = tmp_path / "s.toml"
    p.write_text('run = "nope.toml"\n')
    with pytest.raises(ConfigError, match="nope.toml"):
        plan(p)


def test_plan_expands_points_controllers_seeds_and_sets_m_tilde_from_the_rig(tmp_path: Path) -> None:
    p = plan(_write(tmp_path, 'controllers = ["aretdic", "tdic"]\nseeds = {count = 2, start = 5}\n'
                              '[params."gains.M_tilde_over_M"]\nvalues = [0.5]\n'
                              '[params."rig.sim.stage.resonance_hz"]\nvalues = [160.0, 320.0]\n'))
    assert len(p.tasks) == 2 * 2 * 2
    assert [t.key for t in p.tasks] == list(range(8))
    assert [(t.controller, t.seed) for t in p.tasks[:4]] == [("aretdic", 5), ("aretdic", 6), ("tdic", 5), ("tdic", 6)]
    m160 = p.tasks[0].resolved()
    m320 = p.tasks[4].resolved()
    assert m320.rig.sim is not None and m320.rig.sim.stage.resonance_hz == 320.0
    assert m160.run.gains.M_tilde == pytest.approx(0.5 * 9.894646840072049e-07, rel=1e-9)
    assert m320.run.gains.M_tilde == pytest.approx(m160.run.gains.M_tilde / 4, rel=1e-9)  # M = 1/(G·ωn²)
    assert p.point_of(p.tasks[5]) == {"gains.M_tilde_over_M": 0.5, "rig.sim.stage.resonance_hz": 320.0}


@pytest.mark.parametrize("name", ["mtilde-stability.toml", "robustness-lhs.toml"])
def test_shipped_sweeps_plan(name: str) -> None:
    p = plan(ROOT / "configs" / "sweeps" / name)
    assert p.tasks and all(t.resolved() for t in p.tasks[:3])


@pytest.mark.parametrize("sampling", ["grid", "lhs"])
def test_integer_axes_give_integers(sampling: str) -> None:
    extra = {"steps": 4} if sampling == "grid" else {}
    s = SweepSpec(run="x.toml", sampling=sampling, samples=None if sampling == "grid" else 30,
                  params={"rig.sim.substeps": Axis(min=1.0, max=4.0, integer=True, **extra)})
    vals = [p["rig.sim.substeps"] for p in s.points()]
    assert all(isinstance(v, int) for v in vals) and set(vals) == {1, 2, 3, 4}


class _StopsOnSecondChunk:
    """A runner that runs the first chunk in process and is interrupted in the second."""

    engine = "fake"
    workers = 1

    def __init__(self) -> None:
        self.calls = 0

    def map(self, tasks: Sequence[Task], progress: Progress | None = None) -> list[Outcome]:
        self.calls += 1
        if self.calls == 2:
            raise KeyboardInterrupt
        return [run_task(t) for t in tasks]

    def close(self) -> None:
        pass


def test_an_interrupted_sweep_keeps_the_chunks_that_finished(tmp_path: Path) -> None:
    p = plan(_write(tmp_path, 'duration_s = 0.02\nseeds = [0, 1, 2]\n[params."gains.k1"]\nvalues = [1.0, 2.0]\n'))
    res = run_sweep(p, _StopsOnSecondChunk(), chunk=2)
    assert res.interrupted and res.planned == 6
    assert [r["run"] for r in res.rows] == [0, 1] and [r["seed"] for r in res.rows] == [0, 1]


class _Sizes:
    """A runner that records the chunk sizes it is given and answers at once (no simulation)."""

    engine = "fake"
    workers = 1

    def __init__(self) -> None:
        self.sizes: list[int] = []

    def map(self, tasks: Sequence[Task], progress: Progress | None = None) -> list[Outcome]:
        self.sizes.append(len(tasks))
        return [Outcome(t.key, t.rig_source, t.seed, "aretdic", 1.0, 1.0, 1.0, 0.0, None, None, 0.02, 0.02, 0.0)
                for t in tasks]

    def close(self) -> None:
        pass


def test_chunks_grow_from_four_per_worker_when_they_finish_fast(tmp_path: Path) -> None:
    """Quick chunks grow (at most 4x a step), so compiled runs are not sent a handful at a time."""
    seeds = ", ".join(str(i) for i in range(100))
    p = plan(_write(tmp_path, f'duration_s = 0.02\nseeds = [{seeds}]\n[params."gains.k1"]\nvalues = [1.0, 2.0]\n'))
    r = _Sizes()
    res = run_sweep(p, r)
    assert sum(r.sizes) == 200 and len(res.rows) == 200 and [row["run"] for row in res.rows] == list(range(200))
    assert r.sizes[:3] == [4, 16, 64] and max(r.sizes) <= 4 * 32
    fixed = _Sizes()
    run_sweep(p, fixed, chunk=7)
    assert set(fixed.sizes[:-1]) == {7}

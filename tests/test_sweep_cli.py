"""``puncture-rt sweep``: a small sweep end to end, its tables and plot, and bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config.loading import load_rig
from puncture_rt.apps.sweep.results import read_table

ROOT = Path(__file__).resolve().parents[1]
RUN = str(ROOT / "configs" / "paper-cosine.toml")
cli = CliRunner()
# the run file's rig (hal/sim.toml): its true M = m/T_em, from the rig file itself
TRUE_M = load_rig(ROOT / "hal" / "sim.toml").sim.stage.M_true()

SPEC = f'''run = "{RUN}"
controllers = ["aretdic_i", "artdic"]
duration_s = 0.1
seeds = [0, 1]
[params."gains.M_tilde_over_M"]
values = [0.5, 1.0]
'''


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    d = tmp_path_factory.mktemp("sweep")
    spec = d / "small.toml"
    spec.write_text(SPEC)
    r = cli.invoke(app, ["sweep", str(spec), "--workers", "2", "--out", str(d / "r.parquet"), "--json"])
    assert r.exit_code == 0, r.output
    return d, json.loads(r.stdout)


def test_one_row_per_run_with_parameters_metrics_seed_and_version(swept: tuple[Path, dict[str, object]]) -> None:
    d, info = swept
    assert info["runs"] == 8 and info["engine"] == "local" and info["format"] == "parquet"
    rows = read_table(d / "r.parquet")
    assert [r["run"] for r in rows] == list(range(8))
    assert {(r["controller"], r["seed"], r["gains.M_tilde_over_M"]) for r in rows} == {
        (c, s, m) for c in ("aretdic_i", "artdic") for s in (0, 1) for m in (0.5, 1.0)}
    for r in rows:
        assert r["git_version"] == info["git_version"] and str(r["git_version"]).startswith("0.")
        assert math.isfinite(r["force_rmse_uN"]) and r["planned_s"] == pytest.approx(0.1)
        assert r["M_tilde"] == pytest.approx(r["gains.M_tilde_over_M"] * TRUE_M, rel=1e-9)
        assert "wall_s" not in r
    # seeds differ, so do their measurements
    assert rows[0]["force_rmse_uN"] != rows[1]["force_rmse_uN"]
    assert (d / "r.png").stat().st_size > 1000


def test_csv_holds_the_same_rows(swept: tuple[Path, dict[str, object]], tmp_path: Path) -> None:
    d, _ = swept
    r = cli.invoke(app, ["sweep", str(d / "small.toml"), "--workers", "1", "--out", str(tmp_path / "r.csv"),
                         "--no-plot"])
    assert r.exit_code == 0, r.output
    pq_rows = read_table(d / "r.parquet")
    csv_rows = read_table(tmp_path / "r.csv")
    assert len(csv_rows) == len(pq_rows) and not (tmp_path / "r.png").exists()
    for a, b in zip(pq_rows, csv_rows, strict=True):
        assert float(b["force_rmse_uN"]) == a["force_rmse_uN"]          # repr round-trips exactly
        assert (b["fault"] or None) == a["fault"] and int(b["seed"]) == a["seed"]


def test_dry_run_counts_and_runs_nothing(tmp_path: Path) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    r = cli.invoke(app, ["sweep", str(spec), "--dry-run", "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["runs"] == 8
    assert not list(tmp_path.glob("*.parquet")) and not list(tmp_path.glob("*.csv"))


@pytest.mark.parametrize(("extra", "args", "needle"), [
    ("bogus = 1\n", [], "bogus: unknown key"),
    ('[params."gains.rho"]\nvalues = [2.0]\n', [], "params.gains.rho"),
    ("", ["--out", "r.txt"], "--out"),
    ("", ["--metric", "fault"], "--metric"),
    ("", ["auto"], "ADDRESS"),
])
def test_bad_input_is_one_line_exit_2(tmp_path: Path, extra: str, args: list[str], needle: str) -> None:
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC + extra)
    r = cli.invoke(app, ["sweep", str(spec), *args])
    assert r.exit_code == 2, r.output
    assert needle in r.stderr and "Traceback" not in r.output
    assert len(r.stderr.strip().splitlines()) == 1


def test_refuses_to_overwrite_the_spec(tmp_path: Path) -> None:
    spec = tmp_path / "s.csv"
    spec.write_text(SPEC)
    before = spec.read_text()
    r = cli.invoke(app, ["sweep", str(spec), "--out", str(spec)])
    assert r.exit_code == 2 and "input" in r.stderr and spec.read_text() == before

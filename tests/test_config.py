"""Configuration: loading, the paper's rules, one-line errors, shipped files."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config import RigConfig, RunConfig, load_run, resolve
from puncture_rt.errors import ConfigError

runner = CliRunner()
GOOD = (Path(__file__).resolve().parent.parent / "configs" / "paper-cosine.toml").read_text()


def _set(text: str, table: str, key: str, value: str) -> str:
    """Replace ``key = ...`` inside ``[table]`` (first occurrence after the header)."""
    head = f"[{table}]"
    i = text.index(head)
    j = text.index(f"\n{key} =", i)
    k = text.index("\n", j + 1)
    return text[:j] + f"\n{key} = {value}" + text[k:]


# (name, file text, field named in the message, words of the rule)
BAD: list[tuple[str, str, str, str]] = [
    ("dt zero", _set(GOOD, "gains", "dt_s", "0.0"), "gains.dt_s", "greater than 0"),
    ("dt negative", _set(GOOD, "gains", "dt_s", "-1e-4"), "gains.dt_s", "greater than 0"),
    ("Note 2 violated", _set(GOOD, "impedance", "b_d", "0.01"), "impedance", "b_d² ≥ 4·m_d·k_d"),
    ("rho one", _set(GOOD, "gains", "rho", "1.0"), "gains.rho", "less than 1"),
    ("rho zero", _set(GOOD, "gains", "rho", "0.0"), "gains.rho", "greater than 0"),
    ("p one", _set(GOOD, "gains", "p", "1.0"), "gains.p", "greater than 1"),
    ("c1 zero", _set(GOOD, "gains", "c1", "0.0"), "gains.c1", "greater than 0"),
    ("c2 negative", _set(GOOD, "gains", "c2", "-1.7"), "gains.c2", "greater than 0"),
    ("k1 zero", _set(GOOD, "gains", "k1", "0.0"), "gains.k1", "greater than 0"),
    ("k2 zero", _set(GOOD, "gains", "k2", "0.0"), "gains.k2", "greater than 0"),
    ("k3 negative", _set(GOOD, "gains", "k3", "-54.0"), "gains.k3", "greater than 0"),
    ("gamma zero", _set(GOOD, "gains", "gamma", "0.0"), "gains.gamma", "greater than 0"),
    ("mu zero", _set(GOOD, "gains", "mu", "0.0"), "gains.mu", "greater than 0"),
    ("M tilde zero", _set(GOOD, "gains", "M_tilde", "0.0"), "gains.M_tilde", "greater than 0"),
    ("k_m zero", _set(GOOD, "gains", "k_m", "0.0"), "gains.k_m", "greater than 0"),
    ("alpha negative", _set(GOOD, "gains", "alpha", "-0.3"), "gains.alpha", "greater than or equal to 0"),
    ("k_f negative", _set(GOOD, "impedance", "k_f", "-1.0"), "impedance.k_f", "greater than or equal to 0"),
    ("unknown key", GOOD.replace("[gains]", "[gains]\nkappa = 1.0", 1), "gains.kappa", "unknown key"),
    ("unknown table", GOOD + "\n[extras]\na = 1\n", "extras", "unknown key"),
    ("bad controller", GOOD.replace('controller = "aretdic"', 'controller = "pid"'), "controller", "aretdic"),
    ("string for float", _set(GOOD, "gains", "c1", '"fast"'), "gains.c1", "valid number"),
    ("unknown trajectory", GOOD.replace('kind = "cosine", offset = 250.0', 'kind = "sawtooth", offset = 250.0'),
     "scenario.phases[0].force", "sawtooth"),
    ("negative period", GOOD.replace("amplitude = 250.0, period_s = 2.0", "amplitude = 250.0, period_s = -2.0"),
     "scenario.phases[0].force.cosine.period_s", "greater than or equal to 0.000001"),
    ("no phases", GOOD[: GOOD.index("[[scenario.phases]]")], "scenario.phases", "required"),
    ("bad filter", GOOD.replace('kind = "lowpass2"', 'kind = "kalman"'), "gains.accel_filter.kind", "lowpass"),
    ("invalid TOML", GOOD.replace("c1 = 1.6", "c1 = = 1.6"), "", "invalid TOML"),
    ("schema version", GOOD.replace("schema_version = 1", "schema_version = 7"), "schema_version", "1"),
]


@pytest.mark.parametrize("name,text,field,rule", BAD, ids=[b[0] for b in BAD])
def test_bad_config_one_clear_error(tmp_path: Path, name: str, text: str, field: str, rule: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_run(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}: "), msg
    assert field in msg, msg
    assert rule in msg, msg
    assert "\n" not in msg
    # the CLI: one line on stderr, exit 2, no traceback
    res = runner.invoke(app, ["config", "check", str(f)])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    assert str(f) in res.output


def test_bad_table_has_at_least_15_entries() -> None:
    assert len(BAD) >= 15


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    res = runner.invoke(app, ["config", "check", str(tmp_path / "nope.toml")])
    assert res.exit_code == 2
    assert "file not found" in res.output


def test_shipped_configs_pass_config_check(root: Path) -> None:
    files = sorted((root / "configs").glob("*.toml")) + sorted((root / "hal").glob("*.toml"))
    assert len(files) >= 5
    res = runner.invoke(app, ["config", "check", "--json", *map(str, files)])
    assert res.exit_code == 0, res.output
    assert all(r["status"] == "ok" for r in json.loads(res.output))


def test_embedded_defaults_equal_paper_cosine(root: Path) -> None:
    """The defaults `simulate` runs with no file are the paper-cosine run on hal/sim.toml."""
    shipped = load_run(root / "configs" / "paper-cosine.toml")
    assert shipped.model_copy(update={"rig": None}) == RunConfig()
    with (root / "hal" / "sim.toml").open("rb") as fh:
        assert RigConfig.model_validate(tomllib.load(fh)) == RigConfig()


def test_paper_gains_in_shipped_files(root: Path) -> None:
    """Section IV-C's published values, read back from the files."""
    c = load_run(root / "configs" / "paper-cosine.toml")
    g = c.gains
    assert (g.dt_s, g.M_tilde, g.alpha, g.c1, g.c2, g.rho, g.p) == (1e-4, 0.105e-5, 0.3, 1.6, 1.7, 0.4, 1.3)
    assert (g.k1, g.k2, g.k3, g.gamma, g.mu, g.k_m) == (30.0, 2.6, 54.0, 0.06, 0.005, 3.5)
    assert (c.impedance.m_d, c.impedance.b_d, c.impedance.k_d, c.impedance.k_f) == (0.0015, 300.0, 500.0, 10000.0)
    cp = load_run(root / "configs" / "cell-puncture.toml")
    assert (cp.impedance.m_d, cp.impedance.b_d, cp.impedance.k_d, cp.impedance.k_f) == (0.0018, 240.0, 106.0, 10000.0)
    assert cp.scenario.phases[1].impedance is not None and cp.scenario.phases[1].impedance.k_f == 0.0


def test_overrides_and_rig_resolution(root: Path) -> None:
    cfg = resolve(root / "configs" / "paper-step-kf.toml", overrides=["impedance.k_f=1", 'controller="tdic"'])
    assert cfg.run.impedance.k_f == 1.0
    assert cfg.run.controller.value == "tdic"
    assert cfg.rig_source.endswith("hal/sim.toml")
    with pytest.raises(ConfigError, match="impedance.k_f"):
        resolve(root / "configs" / "paper-step-kf.toml", overrides=["impedance.k_f=-3"])


def test_schema_command_prints_json_schema() -> None:
    res = runner.invoke(app, ["config", "schema"])
    assert res.exit_code == 0
    schema = json.loads(res.output)
    assert "gains" in schema["properties"]
    res = runner.invoke(app, ["config", "schema", "--kind", "rig"])
    assert "backend" in json.loads(res.output)["properties"]


def test_config_check_tells_rig_files_by_content(tmp_path: Path, root: Path) -> None:
    """A rig file is a rig file wherever it lives (its rig-only tables say so)."""
    rig = tmp_path / "my-rig.toml"
    rig.write_text((root / "hal" / "sim.toml").read_text().replace('backend = "sim"', ""))
    res = runner.invoke(app, ["config", "check", "--json", str(rig)])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)[0]["kind"] == "rig"

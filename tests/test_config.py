"""Configuration: loading, the paper's rules, one-line errors, shipped files."""

from __future__ import annotations

import copy
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config import RigConfig, RunConfig, load_run, resolve
from puncture_rt.config._base import apply_overrides, validate
from puncture_rt.core.errors import ConfigError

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
    ("bad controller", GOOD.replace('controller = "aretdic"', 'controller = "pd_x"'), "controller", "aretdic"),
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


def _numeric_leaves(node: object, path: str = "") -> list[tuple[str, object]]:
    """Every number in a model dump, with its override path (``a.b[0].c``)."""
    out: list[tuple[str, object]] = []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _numeric_leaves(v, f"{path}.{k}" if path else k)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _numeric_leaves(v, f"{path}[{i}]")
    elif isinstance(node, int | float) and not isinstance(node, bool):
        out.append((path, node))
    return out


def _names_field(reported: str, path: str) -> bool:
    """``reported`` is ``path``, perhaps with a union tag (``force.cosine.offset``) in between."""
    parts = [p for p in reported.replace("[", ".[").split(".") if p]
    want = [p for p in path.replace("[", ".[").split(".") if p]
    it = iter(parts)
    return all(any(w == p for p in it) for w in want)


RUN_NUMBERS = _numeric_leaves(RunConfig().model_dump(mode="json"))
RIG_NUMBERS = _numeric_leaves(RigConfig().model_dump(mode="json"))


def test_the_walk_finds_the_fields_of_every_table() -> None:
    """The field walk below covers every table (so a new field is covered by itself)."""
    run_tables = {p.split(".")[0].split("[")[0] for p, _ in RUN_NUMBERS}
    assert {"gains", "impedance", "environment", "scenario", "loop", "supervisor", "recording", "telemetry",
            "seed"} <= run_tables
    rig_tables = {p.split(".")[0] for p, _ in RIG_NUMBERS}
    assert {"channels", "force_sensor", "position_sensor", "amplifier", "sim"} <= rig_tables


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "true", '"1.0"'])
def test_every_run_number_refuses_nonfinite_bool_and_string(bad: str) -> None:
    """Every number of the run file, through the real loader and `--set` (issue 10: k1 = true, nan, inf)."""
    for path, _ in RUN_NUMBERS:
        with pytest.raises(ConfigError) as info:
            load_run(None, overrides=[f"{path}={bad}"])
        assert _names_field(info.value.field, path), (path, str(info.value))
        assert "\n" not in str(info.value)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, True])
def test_every_rig_number_refuses_nonfinite_and_bool(bad: object) -> None:
    """Every number of the rig file (amplifier gain = inf, invalid_V = nan, resonance_hz = inf, ...)."""
    base = RigConfig().model_dump(mode="json")
    for path, _ in RIG_NUMBERS:
        data = copy.deepcopy(base)
        apply_overrides(data, [f"{path}=0"], source="rig.toml")  # walk to the leaf
        node: Any = data
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = bad
        with pytest.raises(ConfigError) as info:
            validate(RigConfig, data, source="rig.toml")
        assert _names_field(info.value.field, path), (path, str(info.value))


def test_bad_cases_fail_because_of_their_change(tmp_path: Path, root: Path) -> None:
    """Replaces a test that only counted this table: the unchanged file passes the real
    `config check`, and every bad case differs from it, so each failure above is caused
    by its own edit and not by something else in the file."""
    f = tmp_path / "good.toml"
    f.write_text(GOOD.replace('rig = "../hal/sim.toml"', f'rig = "{root / "hal" / "sim.toml"}"'))
    res = runner.invoke(app, ["config", "check", str(f)])
    assert res.exit_code == 0, res.output
    for name, text, _, _ in BAD:
        assert text != GOOD, name


# (name, --set override, field named, words of the rule): the issue-10 probe's values
UNSAFE: list[tuple[str, str, str, str]] = [
    ("safe voltage nan", "supervisor.safe_voltage_V=nan", "supervisor.safe_voltage_V", "finite"),
    ("safe voltage 1000", "supervisor.safe_voltage_V=1000", "supervisor.safe_voltage_V", "commandable range"),
    ("safe voltage below range", "supervisor.safe_voltage_V=-21", "supervisor.safe_voltage_V", "commandable range"),
    ("force limit inf", "supervisor.force_max_uN=inf", "supervisor.force_max_uN", "finite"),
    ("position min nan", "supervisor.position_min_um=nan", "supervisor.position_min_um", "finite"),
    ("force limit past the AE081", "supervisor.force_max_uN=2500", "supervisor.force_max_uN", "sensor's range"),
    ("position limit past the LK-H022", "supervisor.position_max_um=300", "supervisor.position_max_um",
     "sensor's range"),
    ("position limit below the LK-H022", "supervisor.position_min_um=-300", "supervisor.position_min_um",
     "sensor's range"),
    ("M tilde inf", "gains.M_tilde=inf", "gains.M_tilde", "finite"),
    ("k1 true", "gains.k1=true", "gains.k1", "not a boolean"),
    ("chunk 4.6 EB", "recording.chunk_size_bytes=4611686018427387904", "recording.chunk_size_bytes", "less than"),
    ("ring 2^40", "loop.ring_capacity=1099511627776", "loop.ring_capacity", "less than"),
    ("dt 1e-12", "gains.dt_s=1e-12", "gains.dt_s", "100 Hz"),
    ("dt not whole ns", "gains.dt_s=1.00000005e-4", "gains.dt_s", "whole number of ns"),
    ("phase 1e300 s", "scenario.phases[0].duration_s=1e300", "scenario.phases[0].duration_s", "less than"),
    ("scenario name escapes", 'scenario.name="x/../../../escaped"', "scenario.name", "file name"),
    ("scenario name dot", 'scenario.name=".."', "scenario.name", "file name"),
    ("merged Note 2", "scenario.phases[0].impedance={b_d=1}", "scenario.phases[0].impedance", "Note 2"),
    ("late tick forever", 'faults=[{kind="late_tick", at_s=0.1, value=1e9}]', "faults[0].value", "late_tick"),
    ("stop ramp never ends", "supervisor.stop_slew_V_per_s=1e-300", "supervisor.stop_slew_V_per_s", "greater"),
    ("reference 1e300", "scenario.phases[0].force.offset=1e300", "scenario.phases[0].force", "less than"),
    ("nested arrays", "gains.k1=" + "[" * 3000 + "]" * 3000, "gains.k1", "nested too deeply"),
    ("NUL in out_dir", 'recording.out_dir="a\\u0000b"', "recording.out_dir", "NUL"),
]


@pytest.mark.parametrize("name,override,field,rule", UNSAFE, ids=[u[0] for u in UNSAFE])
def test_unsafe_values_fail_check_simulate_and_run(tmp_path: Path, name: str, override: str, field: str,
                                                    rule: str) -> None:
    """`simulate` and `run` (and `config check` of the same file) exit 2 with one line naming the field."""
    with pytest.raises(ConfigError) as info:
        resolve(None, overrides=[override])
    assert field in info.value.field or info.value.field.startswith(field), str(info.value)
    assert rule in str(info.value), str(info.value)
    for cmd in (["simulate", "--duration", "0.01"], ["run", "--duration", "0.01", "--no-rt"]):
        res = runner.invoke(app, [*cmd, "--set", override])
        assert res.exit_code == 2, (cmd, res.output)
        assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1, res.output
        assert field.split("[")[0] in res.output


def test_config_check_merges_phase_impedance(tmp_path: Path, root: Path) -> None:
    """A phase's partial impedance is checked merged with the one before it (Note 2)."""
    text = (root / "configs" / "cell-puncture.toml").read_text().replace("impedance = { k_f = 0.0 }",
                                                                          "impedance = { b_d = 0.1 }")
    f = tmp_path / "cp.toml"
    f.write_text(text.replace('rig = "../hal/sim-embryo.toml"', f'rig = "{root / "hal" / "sim-embryo.toml"}"'))
    res = runner.invoke(app, ["config", "check", str(f)])
    assert res.exit_code == 2, res.output
    assert "scenario.phases[1].impedance" in res.output and "Note 2" in res.output


def test_config_check_checks_safe_voltage_against_the_rig(tmp_path: Path, root: Path) -> None:
    f = tmp_path / "run.toml"
    assert "[supervisor]" not in GOOD
    f.write_text(GOOD.replace('rig = "../hal/sim.toml"', f'rig = "{root / "hal" / "sim.toml"}"')
                 + "\n[supervisor]\nsafe_voltage_V = 1000.0\n")
    res = runner.invoke(app, ["config", "check", str(f)])
    assert res.exit_code == 2, res.output
    assert "supervisor.safe_voltage_V" in res.output and "[-20, 150]" in res.output


def test_deeply_nested_toml_is_one_line(tmp_path: Path) -> None:
    f = tmp_path / "deep.toml"
    f.write_text("[gains]\nk1 = " + "[" * 5000 + "]" * 5000 + "\n")
    res = runner.invoke(app, ["config", "check", str(f)])
    assert res.exit_code == 2 and "nested too deeply" in res.output and "Traceback" not in res.output


def test_set_fills_missing_tables_from_defaults_and_takes_indexes() -> None:
    run = load_run(None, overrides=["scenario.name=probe", "scenario.phases[0].duration_s=0.5"])
    assert run.scenario.name == "probe" and run.scenario.phases[0].duration_s == 0.5
    assert run.scenario.phases[0].force == RunConfig().scenario.phases[0].force
    with pytest.raises(ConfigError, match="out of range"):
        load_run(None, overrides=["scenario.phases[3].duration_s=1"])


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
    assert cfg.run.controller == "tdic"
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


def test_adaptation_choice_and_its_bounds(root: Path) -> None:
    """gains.adaptation selects eq. 27 verbatim or a bounded law; k_max must lie above k_m (issue 19)."""
    c = load_run(root / "configs" / "paper-cosine.toml")
    assert c.gains.adaptation.value == "projection" and c.gains.k_max == 1e5
    cfg = resolve(root / "configs" / "paper-cosine.toml", overrides=['gains.adaptation="paper"'])
    assert cfg.run.gains.adaptation.value == "paper"
    with pytest.raises(ConfigError, match="gains.k_max"):
        resolve(root / "configs" / "paper-cosine.toml", overrides=["gains.k_max=3.0"])
    with pytest.raises(ConfigError, match="gains.adaptation"):
        resolve(root / "configs" / "paper-cosine.toml", overrides=['gains.adaptation="sigma"'])

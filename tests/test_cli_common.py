"""Command-line inputs (issue 10): durations, rates, output files and folders.

Each bad input gets exit 2 and one line naming the option and value; no output file
is overwritten without --force, and no input ever.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app

runner = CliRunner()
QUICK = ["--duration", "0.01"]


def _one_line_exit_2(args: list[str], *words: str) -> str:
    res = runner.invoke(app, args)
    assert res.exit_code == 2, (args, res.output)
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1, res.output
    for w in words:
        assert w in res.output, (w, res.output)
    return res.output


@pytest.mark.parametrize("value", ["inf", "1e300", "nan", "0", "-1", "86401"])
@pytest.mark.parametrize("cmd", [["simulate"], ["run", "--no-rt"], ["latency-test"]])
def test_duration_bounds(cmd: list[str], value: str) -> None:
    _one_line_exit_2([*cmd, "--duration", value], "--duration")


@pytest.mark.parametrize("value", ["1e-3", "99", "100001", "inf", "nan", "0", "3"])
@pytest.mark.parametrize("cmd", [["run", "--no-rt", *QUICK], ["latency-test", "--duration", "0.01"]])
def test_rate_bounds(cmd: list[str], value: str) -> None:
    _one_line_exit_2([*cmd, "--rate", value], "--rate")


def test_simulate_out_refuses_existing_file_without_force(tmp_path: Path) -> None:
    out = tmp_path / "a.mcap"
    out.write_bytes(b"precious")
    _one_line_exit_2(["simulate", *QUICK, "--out", str(out)], "exists", "--force")
    assert out.read_bytes() == b"precious"
    res = runner.invoke(app, ["simulate", *QUICK, "--out", str(out), "--force"])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_simulate_never_overwrites_its_config_or_rig(tmp_path: Path, root: Path) -> None:
    (tmp_path / "configs").mkdir()
    (tmp_path / "hal").mkdir()
    cfg = tmp_path / "configs" / "paper-cosine.toml"
    shutil.copy(root / "configs" / "paper-cosine.toml", cfg)
    shutil.copy(root / "hal" / "sim.toml", tmp_path / "hal" / "sim.toml")
    before = cfg.read_bytes(), (tmp_path / "hal" / "sim.toml").read_bytes()
    for target in (cfg, tmp_path / "hal" / "sim.toml", tmp_path / "configs" / ".." / "hal" / "sim.toml"):
        _one_line_exit_2(["simulate", str(cfg), *QUICK, "--out", str(target), "--force"], "input")
    assert (cfg.read_bytes(), (tmp_path / "hal" / "sim.toml").read_bytes()) == before


def test_replay_export_never_overwrites_the_recording(tmp_path: Path) -> None:
    rec = tmp_path / "x.mcap"
    assert runner.invoke(app, ["simulate", *QUICK, "--out", str(rec)]).exit_code == 0
    before = rec.read_bytes()
    _one_line_exit_2(["replay", "export", str(rec), "--csv", str(rec), "--force"], "input")
    link = tmp_path / "link.csv"
    link.symlink_to(rec)
    _one_line_exit_2(["replay", "export", str(rec), "--csv", str(link), "--force"], "input")
    _one_line_exit_2(["replay", "plot", str(rec), "--out", str(rec), "--force"], "input")
    assert rec.read_bytes() == before
    csv = tmp_path / "x.csv"
    assert runner.invoke(app, ["replay", "export", str(rec), "--csv", str(csv)]).exit_code == 0
    _one_line_exit_2(["replay", "export", str(rec), "--csv", str(csv)], "exists")
    assert runner.invoke(app, ["replay", "export", str(rec), "--csv", str(csv), "--force"]).exit_code == 0


@pytest.mark.parametrize("cmd", [["simulate", *QUICK, "--out", "/proc/puncture-rt-test/x.mcap"],
                                 ["run", "--no-rt", *QUICK, "--set", 'recording.out_dir="/proc/puncture-rt-test"']])
def test_out_dir_under_proc_is_one_line(cmd: list[str]) -> None:
    _one_line_exit_2(cmd, "/proc/puncture-rt-test", "cannot write")


def test_scenario_name_cannot_escape_out_dir(tmp_path: Path) -> None:
    out_dir = tmp_path / "runs"
    _one_line_exit_2(["run", "--no-rt", *QUICK, "--set", f'recording.out_dir="{out_dir}"',
                      "--set", 'scenario.name="x/../../../escaped"'], "scenario.name")
    assert not out_dir.exists() or not any(out_dir.iterdir())
    assert not (tmp_path.parent / "escaped").exists()


def test_output_to_a_closed_pipe_ends_quietly() -> None:
    # `puncture-rt config schema | head -1`: the reader is gone before the write; the
    # command ends with exit 0 and says nothing (no "error: Broken pipe", no traceback)
    import os
    import subprocess
    import sys

    r, w = os.pipe()
    os.close(r)
    env = {**os.environ, "PUNCTURE_RT_AOT_HINTED": "1"}
    try:
        res = subprocess.run([sys.executable, "-m", "puncture_rt.cli.main", "config", "schema"], stdout=w,
                             stderr=subprocess.PIPE, text=True, timeout=120, env=env)
    finally:
        os.close(w)
    assert res.returncode == 0, res.stderr
    assert res.stderr == "", res.stderr


@pytest.mark.parametrize("cmd", [["monitor", "--duration", "1"], ["foxglove", "--duration", "1"], ["stop"],
                                 ["replay", "publish", "__FILE__"]])
def test_a_bad_rig_name_names_the_rig_option(cmd: list[str], tmp_path: Path) -> None:
    # checked by the command before any session opens; the library's own check names its parameter
    if "__FILE__" in cmd:
        f = tmp_path / "x.mcap"
        f.write_bytes(b"")
        cmd = [str(f) if c == "__FILE__" else c for c in cmd]
    _one_line_exit_2([*cmd, "--rig", "bad!name"], "--rig='bad!name'")


def test_library_errors_name_parameters_not_cli_flags() -> None:
    # the CLI checks its options first (with their flags); below it, library code speaks of its own names
    import re

    src = Path(__file__).resolve().parents[1] / "src" / "puncture_rt"
    found = []
    for p in src.rglob("*.py"):
        if "cli" in p.relative_to(src).parts or p.name == "core/compile/aot.py":  # _aot: its own `python -m` command line
            continue
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            if re.search(r"option\s*[:=]\s*(str\s*=\s*)?\"--", line):
                found.append(f"{p.relative_to(src)}:{i}: {line.strip()}")
    assert not found, found


def test_a_broken_pipe_that_is_not_stdout_is_an_error() -> None:
    # a socket or a child's pipe breaking is a failure (exit 1, one line), not the reader of stdout leaving
    import typer

    from puncture_rt.cli._common import handled

    with pytest.raises(typer.Exit) as ei:
        with handled():
            raise BrokenPipeError(32, "Broken pipe")
    assert ei.value.exit_code == 1


def _commands() -> list[tuple[list[str], object]]:
    import typer.main

    out: list[tuple[list[str], object]] = []

    def walk(cmd: object, path: list[str]) -> None:
        out.append((path, cmd))
        for name, sub in (getattr(cmd, "commands", None) or {}).items():
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), [])
    return out


@pytest.mark.parametrize("path, cmd", _commands(), ids=lambda v: " ".join(v) if isinstance(v, list) else "")
def test_help_texts_print_as_written(path: list[str], cmd: object) -> None:
    """Issue 22: no help text loses brackets to rich markup ("[gains]") or shows RST (``x``, :func:)."""
    res = runner.invoke(app, [*path, "--help"])
    assert res.exit_code == 0, res.output
    flat = " ".join(res.output.split())
    texts = [getattr(cmd, "help", None) or ""] + [getattr(p, "help", None) or "" for p in getattr(cmd, "params", [])]
    for text in texts:
        for para in text.split("\n\n"):
            words = " ".join(para.split())
            if words:
                assert words in flat, (path, words)
    for markup in ("``", ":func:", ":mod:", ":class:", "[/", "[bold"):
        assert markup not in res.output, (path, markup)

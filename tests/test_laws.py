"""The controller registry (config/laws.py): every law by name, the run file, the CLI, and a plugin's law.

Parametrized over the registry, so a law added to the package or installed as a plugin is
checked by the same tests.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.config import laws
from puncture_rt.config.controller import Gains, Impedance
from puncture_rt.config.loading import load_run, resolve
from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my_law" / "src"
runner = CliRunner()


@pytest.mark.parametrize("name", laws.names())
def test_every_law_keeps_the_conventions(name: str) -> None:
    """Outputs first, recorded signals among the sample's slots, tuning keys that a run file has."""
    from puncture_rt.blocks.controllers import make_controller

    law = laws.get(name)
    assert law.builtin and law.name == name and set(law.signals) <= set(laws.SIGNAL_SLOTS)
    ctl = make_controller(name, Gains(), Impedance())
    assert len(ctl.state) == ctl.state_size >= 6 and len(ctl.params) == ctl.params_size
    assert ctl.params[0] == ctl.law >= 0  # the package's dispatch code
    u = ctl.step(10.0, 100.0, 12.0, 0.0, 0.0, 150.0).u_V
    assert u == ctl.state[0] and np.isfinite(u)
    for key in law.tuning:
        table, *rest = key.split(".")
        fields = {"gains": Gains.model_fields, "impedance": Impedance.model_fields}.get(table)
        if table == "controllers":
            assert rest[0] == name and law.params is not None
            fields = law.params.model_fields
            rest = rest[1:]
        assert fields is not None and rest[0] in fields, key


def test_unknown_controller_is_one_line_naming_the_field(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"controller: no such controller .nope. \(one of tdic, .*pid"):
        resolve(None, overrides=['controller="nope"'])
    f = tmp_path / "bad.toml"
    f.write_text('controller = "nope"\n')
    r = runner.invoke(app, ["config", "check", str(f)])
    assert r.exit_code == 2 and "controller" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["simulate", "--controller", "nope", "--duration", "0.1"])
    assert r.exit_code == 2 and "no such controller" in r.output
    with pytest.raises(ConfigError, match=r"controllers\.nope: no such controller .nope."):
        resolve(None, overrides=["controllers.nope.x=1.0"])


def test_the_schema_and_the_cli_list_the_registry() -> None:
    r = runner.invoke(app, ["config", "schema", "--kind", "run"])
    assert r.exit_code == 0, r.output
    props = json.loads(r.stdout)["properties"]
    assert props["controller"]["enum"] == laws.names()
    assert "pid" in props["controllers"]["properties"]
    assert "kp_V_per_um" in props["controllers"]["properties"]["pid"]["properties"]
    r = runner.invoke(app, ["config", "laws", "--json"])
    assert r.exit_code == 0, r.output
    rows = {x["name"]: x for x in json.loads(r.stdout)}
    assert list(rows) == laws.names() and rows["pid"]["params"] == "[controllers.pid]"


def test_the_run_files_load_unchanged() -> None:
    files = sorted((ROOT / "configs").glob("*.toml"))
    assert files
    for f in files:
        run = load_run(f)
        assert run.controller in laws.names() and run.controllers == {}
    assert RunConfig().controller == "aretdic"


def test_a_name_is_registered_once() -> None:
    from puncture_rt.blocks.controllers.pid import LAW, PID

    class Other(PID):
        pass

    with pytest.raises(laws.LawError, match="registered already"):
        laws.register(laws.Law(name="pid", summary="x", controller=Other))
    assert laws.get("pid") is LAW
    with pytest.raises(laws.LawError, match="not recorded slots"):
        laws.Law(name="y", summary="x", controller=Other, signals={"u_v": "no"})


@pytest.fixture
def ff_p(monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    """The example plugin, registered in-process (the entry point's way is the subprocess test below)."""
    monkeypatch.syspath_prepend(str(EXAMPLE))
    import my_law

    law = laws.register(my_law.LAW)
    yield my_law
    laws.unregister(law.name)


def test_a_registered_plugin_simulates_in_its_own_linked_tick(ff_p) -> None:  # type: ignore[no-untyped-def]
    from puncture_rt.run.clocks.lockstep import simulate
    from puncture_rt.tick.compose import tick_kernels
    from puncture_rt.tick.kernel import BUILTIN

    assert not laws.get("ff_p").builtin and "ff_p" in laws.names()
    cfg = resolve("configs/paper-cosine.toml",
                  overrides=["telemetry.enabled=false", "controllers.ff_p.kp_V_per_um=0.2"])
    res = simulate(cfg, controller="ff_p", duration_s=0.3)
    assert res.summary.controller == "ff_p" and res.summary.final_state == "finished", res.summary.fault
    run = res.samples[res.samples["state"] == 2]
    assert len(run) == 3000
    # eq. F1 from the recorded samples: u = x_d/G − k_p·(x − x_d), its terms in the law's slots
    e = run["x_um"] - run["x_ref_um"]
    np.testing.assert_array_equal(run["s"], e)
    np.testing.assert_array_equal(run["u_raw_v"], run["x_ref_um"] * 1.0 + (-0.2 * e))
    ctl = ff_p.FfP(cfg.run.gains, cfg.run.impedance, cfg.run.law_params("ff_p"))
    assert tick_kernels(ctl) is not BUILTIN and tick_kernels(ctl) is tick_kernels(ctl)  # linked once per process


def _plugin_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """An environment where the example is installed as pip would: a dist-info with its entry points."""
    info = tmp_path / "site" / "my_law-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: my-law\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[puncture_rt.controllers]\nff_p = my_law:LAW\n"
                                           "broken = no_such_module:LAW\n")
    path = os.pathsep.join([str(tmp_path / "site"), str(EXAMPLE), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path, **extra}


def _cli(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", "from puncture_rt.cli.main import main; main()", *args],
                          env=env, capture_output=True, text=True, timeout=900, cwd=ROOT)


def test_an_installed_plugin_is_found_by_its_entry_point_compiled_and_interpreted(tmp_path: Path) -> None:
    """``pip install -e examples/my_law`` as entry points on the path: ``-c ff_p`` runs, JIT and interpreted."""
    got = {}
    for jit in ("1", "0"):
        env = _plugin_env(tmp_path / jit, PUNCTURE_RT_JIT=jit)
        p = _cli(env, "simulate", "--controller", "ff_p", "--duration", "0.2", "--json")
        assert p.returncode == 0, p.stderr
        # a broken plugin is one line on stderr and does not stop the others
        assert "controller plugin 'broken' (no_such_module:LAW) cannot be loaded" in p.stderr
        d = json.loads(p.stdout)
        assert d["controller"] == "ff_p" and d["final_state"] == "finished"
        got[jit] = d["overall"]
    assert got["1"] == got["0"]  # the same source, compiled and interpreted
    p = _cli(_plugin_env(tmp_path / "laws"), "config", "laws", "--json")
    rows = {x["name"]: x for x in json.loads(p.stdout)}
    assert rows["ff_p"]["builtin"] is False and rows["ff_p"]["module"] == "my_law"


def test_a_registered_plugin_runs_in_run(ff_p, tmp_path: Path,  # type: ignore[no-untyped-def]
                                         tolerant_rig: Path) -> None:
    from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
    from puncture_rt.recording.reader import read_recording
    from puncture_rt.service.realtime import run

    out = tmp_path / "ff_p.mcap"
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig,
                  overrides=["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES])
    summary = run(cfg, controller="ff_p", duration_s=0.3, out_path=out, rt=False)
    assert summary.controller == "ff_p" and summary.final_state == "finished", summary.fault
    s = read_recording(out).samples
    s = s[s["state"] == 2]
    assert len(s) > 0
    np.testing.assert_array_equal(s["u_raw_v"], s["x_ref_um"] * 1.0 + (-0.1 * (s["x_um"] - s["x_ref_um"])))


def test_under_the_ahead_of_time_kernels_a_plugin_says_so_in_one_line_and_runs_on_the_jit(tmp_path: Path) -> None:
    """The ahead-of-time module holds the package's laws only: a plugin's tick is then linked on numba's JIT."""
    from puncture_rt.core.compile import aot

    if aot.load()[0] is None:
        pytest.skip("no ahead-of-time kernels built for these sources (python3 tasks.py aot)")
    got, said = {}, {}
    for flag in ("1", "0"):
        env = _plugin_env(tmp_path / flag, PUNCTURE_RT_AOT=flag, PUNCTURE_RT_JIT="1")
        p = _cli(env, "simulate", "-c", "ff_p", "--duration", "0.2", "--json")
        assert p.returncode == 0, p.stderr
        said[flag] = [x for x in p.stderr.splitlines() if "ahead-of-time" in x]
        got[flag] = json.loads(p.stdout)["overall"]
    assert len(said["1"]) == 1 and "'ff_p' is not in the ahead-of-time kernels" in said["1"][0]
    assert said["0"] == []
    assert got["1"] == got["0"]  # the JIT-linked tick under the AOT module computes what the JIT alone does

"""Property-based tests (hypothesis) over run and rig files, ``--set`` values and MCAP bytes.

The property for every input is the one the developers' guide states: either exit 2
with one line naming the file, field or value, or correct acceptance; never a
traceback and never a hang. "Correct acceptance" is checked, not assumed: an accepted
configuration holds only finite numbers, its safe voltage is one the rig can command,
and the loop body builds from it; an accepted ``--set`` value runs a short simulation;
a damaged recording either opens (with at most the original samples and a warning when
something was skipped) or is refused with one line.

Examples are few and bounded (``max_examples``), so the file runs in well under a minute;
Zenoh command payloads are covered in tests/test_telemetry.py.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from typer.testing import Result

from _cli import invoke
from puncture_rt.config.loading import resolve
from puncture_rt.core.errors import ConfigError
from puncture_rt.recording.reader import read_recording
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.recording.writer import McapRecorder

ROOT = Path(__file__).resolve().parent.parent
#: Every run, CI included, draws new examples within the same fixed budget; the seed is
#: printed (the session's first line from this file, and in every failure's report), and
#: PUNCTURE_RT_PROPERTY_SEED=N replays that run. PUNCTURE_RT_PROPERTY_SCALE=10 explores
#: ten times more examples.
SEED = int(os.environ.get("PUNCTURE_RT_PROPERTY_SEED") or random.SystemRandom().randrange(2**32))
_SCALE = max(1, int(os.environ.get("PUNCTURE_RT_PROPERTY_SCALE", "1")))
SETTINGS = settings(max_examples=50 * _SCALE, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
HANG_S = 30
_printed: list[bool] = []


@pytest.fixture(autouse=True)
def _print_seed(request: pytest.FixtureRequest) -> None:
    """The seed: once on the terminal, and in the report of any failing test of this file."""
    again = f"PUNCTURE_RT_PROPERTY_SEED={SEED} replays these examples"
    request.node.add_report_section("call", "property seed", again)
    if not _printed:
        _printed.append(True)
        reporter = request.config.pluginmanager.get_plugin("terminalreporter")
        capman = request.config.pluginmanager.get_plugin("capturemanager")
        if reporter is not None and capman is not None:
            with capman.global_and_fixture_disabled():  # past the capture, onto the terminal
                reporter.ensure_newline()
                reporter.write_line(f"tests/test_properties.py: {again}")


def _assert_exit_0_or_one_line_2(res: Result, args: list[str]) -> None:
    assert "Traceback" not in res.output, (args, res.output)
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise AssertionError(f"{args}: uncaught {res.exception!r}") from res.exception
    assert res.exit_code in (0, 2), (args, res.exit_code, res.output)
    if res.exit_code == 2:
        errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
        assert len(errors) == 1, (args, res.output)


# --------------------------------------------------------------------------- TOML values
def _toml_float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


_scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(_toml_float),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.sampled_from(["true", "false", "0", "-0.0", "1e-12", "1e300", "4611686018427387904", "1099511627776",
                     '""', '"x/../../../escaped"', '".."', '"a\\u0000b"', "1979-05-27", "[]", "{}"]),
    st.text(max_size=12).map(json.dumps),
)
_nested = st.integers(min_value=1, max_value=3000).map(lambda d: "[" * d + "]" * d)
toml_values = st.one_of(
    _scalars,
    _nested,
    st.lists(_scalars, max_size=4).map(lambda xs: "[" + ", ".join(xs) + "]"),
    st.dictionaries(st.sampled_from(["b_d", "k_f", "m_d", "kind", "value", "x"]), _scalars, max_size=3)
    .map(lambda d: "{" + ", ".join(f"{k} = {v}" for k, v in d.items()) + "}"),
    st.text(max_size=20),  # not TOML at all: --set takes it as a string, a file fails to parse
)

_ASSIGN = re.compile(r"^(\s*[A-Za-z_][A-Za-z0-9_]*\s*=\s*)(.*?)(\s*#.*)?$")


def _mutate(text: str, line_no: int, value: str) -> str:
    """Replace the value of the ``line_no``-th ``key = value`` line (mod their count)."""
    lines = text.splitlines()
    idx = [i for i, ln in enumerate(lines) if _ASSIGN.match(ln) and not ln.lstrip().startswith("#")]
    i = idx[line_no % len(idx)]
    m = _ASSIGN.match(lines[i])
    assert m is not None
    lines[i] = m.group(1) + value
    return "\n".join(lines) + "\n"


def _all_finite(obj: Any) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_all_finite(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return all(_all_finite(v) for v in obj)
    return True


def _accepted_correctly(run_file: Path | None, rig_file: Path | None, overrides: list[str] | None = None) -> None:
    """What an accepted configuration must be: finite, safe on its rig, and buildable."""
    from puncture_rt.run.sinks import BlockSink
    from puncture_rt.tick.compose import build_body

    cfg = resolve(run_file, rig_path=rig_file, overrides=overrides)
    assert _all_finite(cfg.run.model_dump()) and _all_finite(cfg.rig.model_dump())
    lo, hi = cfg.rig.output_range_V
    assert lo <= cfg.run.supervisor.safe_voltage_V <= hi
    body = build_body(cfg, BlockSink(lambda _b: None, lambda *_a: None))
    assert body.stop_ramp_ticks_max < 10**8  # a stop ends


RUN_TEXT = (ROOT / "configs" / "cell-puncture.toml").read_text().replace(
    'rig = "../hal/sim-embryo.toml"', f'rig = "{ROOT / "hal" / "sim-embryo.toml"}"')
RIG_TEXT = (ROOT / "hal" / "sim.toml").read_text()


@SETTINGS
@seed(SEED)
@given(kind=st.sampled_from(["run", "rig"]), line_no=st.integers(min_value=0, max_value=10_000), value=toml_values)
def test_file_values(tmp_path: Path, kind: str, line_no: int, value: str) -> None:
    """One value of a run file (cell-puncture.toml) or rig file (sim.toml) replaced, through `config check`."""
    f = tmp_path / f"{kind}.toml"
    f.write_text(_mutate(RUN_TEXT if kind == "run" else RIG_TEXT, line_no, value), encoding="utf-8")
    args = ["config", "check", str(f)]
    res = invoke(args, HANG_S)
    _assert_exit_0_or_one_line_2(res, args)
    if res.exit_code == 2:
        assert str(f) in res.output
    else:
        run_file, rig_file = (f, None) if kind == "run" else (None, f)
        fits = True
        try:
            _accepted_correctly(run_file, rig_file)
        except ConfigError:
            # a rig file valid on its own that the embedded run's limits do not fit (seen: a force
            # sensor range of ±1 µN under the default 1500 µN force limit): `config check RIG`
            # checks the rig alone, and the run on it must refuse in one line (below)
            if kind == "run":
                raise
            fits = False
        if kind == "run" or "nidaq" not in f.read_text():
            sim = ["simulate", *([str(run_file)] if run_file else []), *(["--rig", str(rig_file)] if rig_file else []),
                   "--duration", "0.005"]
            res = invoke(sim, HANG_S)
            _assert_exit_0_or_one_line_2(res, sim)
            assert fits or res.exit_code == 2, res.output


def _set_keys() -> list[str]:
    from puncture_rt.config.run import RunConfig

    keys: list[str] = []

    def walk(node: Any, path: str) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, f"{path}.{k}" if path else k)
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{path}[{i}]")
        else:
            keys.append(path)

    walk(RunConfig().model_dump(mode="json"), "")
    return keys + ["scenario.phases[0].impedance", "faults", "scenario.phases[5].name", "gains", "nokey.x", "a..b"]


@settings(max_examples=30 * _SCALE, deadline=None, database=None)
@seed(SEED)
@given(key=st.sampled_from(_set_keys()), value=toml_values)
def test_set_values(key: str, value: str) -> None:
    """``simulate --set key=value``: exit 2 with one line, or a short run that completes."""
    override = f"{key}={value}"
    args = ["simulate", "--duration", "0.002", "--set", override, "--set", "telemetry.enabled=false"]
    res = invoke(args, HANG_S)
    _assert_exit_0_or_one_line_2(res, args)
    if res.exit_code == 0:
        _accepted_correctly(None, None, [override, "telemetry.enabled=false"])


# --------------------------------------------------------------------------- MCAP bytes
@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    n = 3000
    r = np.zeros(n, dtype=SAMPLE_DTYPE)
    r["seq"] = np.arange(n)
    r["t_ns"] = np.arange(n) * 100_000
    r["t_s"] = r["t_ns"] * 1e-9
    r["f_un"] = np.linspace(0, 500, n)
    r["f_ref_un"] = r["f_un"] + 1.0
    r["x_um"] = 50.0
    r["state"] = 2
    p = tmp_path_factory.mktemp("rec") / "r.mcap"
    rec = McapRecorder(p, t0_ns=1, chunk_size=16 * 1024, compression="zstd")
    rec.write_run_metadata({"run": {"controller": "aretdic", "scenario": {"name": "x"}}, "rig": {"name": "sim"}},
                           ["a", "b"], {})
    rec.write_event(0, 0, "transition", {"to": "running"})
    rec.write_samples(r, ["a", "b"])
    rec.close({"ok": True})
    return p.read_bytes()


_mutations = st.lists(st.tuples(st.sampled_from(["flip", "zero", "set", "cut", "insert", "delete"]),
                                st.floats(min_value=0.0, max_value=1.0), st.integers(min_value=1, max_value=64),
                                st.integers(min_value=0, max_value=255)), min_size=1, max_size=4)


def _apply(data: bytes, muts: list[tuple[str, float, int, int]]) -> bytes:
    b = bytearray(data)
    for kind, where, n, byte in muts:
        if not b:
            break
        at = min(int(where * len(b)), len(b) - 1)
        if kind == "flip":
            for k in range(at, min(at + n, len(b))):
                b[k] ^= 1 << (byte % 8)
        elif kind == "zero":
            b[at:at + n] = bytes(len(b[at:at + n]))
        elif kind == "set":
            b[at:at + n] = bytes([byte]) * len(b[at:at + n])
        elif kind == "cut":
            del b[at:]
        elif kind == "insert":
            b[at:at] = bytes([byte]) * n
        else:
            del b[at:at + n]
    return bytes(b)


@settings(max_examples=50 * _SCALE, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@seed(SEED)
@given(muts=_mutations)
def test_mcap_byte_mutations(tmp_path: Path, recording: bytes, muts: list[tuple[str, float, int, int]]) -> None:
    p = tmp_path / "m.mcap"
    p.write_bytes(_apply(recording, muts))
    args = ["replay", "info", str(p), "--json"]
    res = invoke(args, HANG_S)
    _assert_exit_0_or_one_line_2(res, args)
    if res.exit_code == 0:
        info = json.loads(res.stdout)
        assert info["samples"] <= 3000 + 64 * 4
        rec = read_recording(p)
        if len(rec.samples) < 3000 and not rec.truncated:
            assert rec.problems, "samples went missing without a problem being reported"
    for extra in (["metrics", str(p)], ["export", str(p), "--csv", str(tmp_path / "o.csv"), "--force"]):
        res = invoke(["replay", *extra], HANG_S)
        _assert_exit_0_or_one_line_2(res, extra)


# --------------------------------------------------------------------------- every command's options
# Issue 22 item 5: every command, its options drawn from what a careless user or an attacker
# types. The long work behind a command (a simulation, a tuning, a sweep, a network session)
# is replaced by a stub that raises _Accepted: the property is about what happens *before*
# the work, where every check must be. Asserted: no traceback (from the exception, not the
# text), an exit code in the documented set, one error line for a refusal and no file
# written or changed by a refusal.
DOCUMENTED = {0, 2, 3, 4, 5}


class _Accepted(Exception):
    """The command got past its checks and started its work (a stub raised this)."""


_STUBS = [("puncture_rt.run.clocks.lockstep", "simulate"), ("puncture_rt.run.clocks.lockstep", "warm_up"),
          ("puncture_rt.service.realtime", "run"), ("puncture_rt.service.latency", "latency_test"),
          ("puncture_rt.apps.tuning.identify", "identify"), ("puncture_rt.apps.tuning.tuner", "tune"),
          ("puncture_rt.apps.sweep.engine", "make_runner"), ("puncture_rt.apps.reproduction", "reproduce"),
          ("puncture_rt.replay.resim", "resimulate"), ("puncture_rt.telemetry.replay_publish", "replay_publish"),
          ("puncture_rt.telemetry.monitor", "run_monitor"), ("puncture_rt.telemetry.session", "open_session"),
          ("puncture_rt.telemetry.foxglove_bridge", "run_foxglove_bridge")]


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    def _stub(*_a: object, **_k: object) -> None:
        raise _Accepted

    for mod, name in _STUBS:
        monkeypatch.setattr(importlib.import_module(mod), name, _stub)


_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.sampled_from(["0", "-1", "1", "2", "3", "1e300", "1e-300", "86401", "90000", "9223372036854775808",
                     "true", "", "nan", "-inf", "1_000", "0x10", "1e400", "50", "51", "65536"]),
)
#: output names relative to the work folder: an input, links to it, existing files, bad places
_OUTS = ["in.mcap", "link.png", "hard.csv", "rig.toml", "cfg.toml", "exists.png", "exists.csv", "exists.toml",
         "new.png", "new.csv", "new.mcap", "new.toml", "new.parquet", "new.txt", "sub/new.png", "folder",
         "exists.png/x.png", "/proc/puncture-rt-x/o.png", "/proc/x.toml", "", "."]
#: input names: a recording, another tool's MCAP, a rig, a run file, a sweep file, missing, a folder
_INS = ["in.mcap", "foreign.mcap", "rig.toml", "cfg.toml", "spec.toml", "missing.mcap", "folder", "exists.png"]

# command → (fixed arguments, {option: kind}); kinds: num, out, in, str, flag
COMMANDS: dict[str, tuple[list[str], dict[str, str]]] = {
    "simulate": (["simulate"], {"--duration": "num", "--seed": "num", "--out": "out", "--rig": "in",
                                "--force": "flag", "CONFIG": "in"}),
    "run": (["run", "--no-rt"], {"--duration": "num", "--rate": "num", "--out": "out", "--rig": "in",
                                 "--force": "flag"}),
    "latency-test": (["latency-test"], {"--rate": "num", "--duration": "num", "--busy-wait-us": "num"}),
    "tune": (["tune", "cfg.toml"], {"--budget": "num", "--seeds": "num", "--duration": "num", "--M": "num",
                                    "--chatter-weight": "num", "--workers": "num", "--out": "out", "--rig": "in",
                                    "--force": "flag"}),
    "identify": (["identify"], {"--step-v": "num", "--bias-v": "num", "--rig": "in"}),
    "sweep": (["sweep", "spec.toml"], {"--workers": "num", "--out": "out", "--plot": "out", "--metric": "str",
                                       "--dry-run": "flag", "--no-plot": "flag", "--force": "flag"}),
    "reproduce": (["reproduce", "--root", str(ROOT)], {"--seeds": "num", "--workers": "num", "--docs": "out",
                                                       "--only": "str"}),
    "analyze": (["analyze", "steady-state", str(ROOT / "configs" / "paper-step-kf.toml")],
                {"--f-d": "num", "--x-d": "num"}),
    "replay info": (["replay", "info"], {"FILE": "in"}),
    "replay metrics": (["replay", "metrics"], {"FILE": "in"}),
    "replay export": (["replay", "export", "in.mcap"], {"--csv": "out", "--force": "flag"}),
    "replay plot": (["replay", "plot", "in.mcap"], {"--out": "out", "--force": "flag"}),
    "replay publish": (["replay", "publish", "in.mcap"], {"--speed": "num", "--rig": "str"}),
    "replay resimulate": (["replay", "resimulate", "in.mcap"], {"--out": "out", "--plot": "out", "--rig": "in",
                                                                "-c": "str", "--force": "flag"}),
    "monitor": (["monitor"], {"--duration": "num", "--rig": "str"}),
    "stop": (["stop", "--rig", "sim"], {"--timeout": "num", "--rig": "str"}),
    "foxglove": (["foxglove"], {"--port": "num", "--duration": "num", "--rig": "str"}),
}
_strings = st.one_of(st.sampled_from(["aretdic", "pid", "../x", "a/b", "", "force_rmse_uN", "table1", "nope",
                                      "x" * 300, "sim", "[red]x[/]"]), st.text(max_size=12))


@st.composite
def _command_lines(draw: st.DrawFn) -> tuple[str, list[str]]:
    name = draw(st.sampled_from(sorted(COMMANDS)))
    fixed, options = COMMANDS[name]
    chosen = draw(st.lists(st.sampled_from(sorted(options)), min_size=1, max_size=3, unique=True))
    args = list(fixed)
    for opt in chosen:
        kind = options[opt]
        value = {"num": _numbers, "out": st.sampled_from(_OUTS), "in": st.sampled_from(_INS),
                 "str": _strings, "flag": st.none()}[kind]
        v = draw(value)
        if kind == "flag":
            args.append(opt)
        elif opt.isupper():  # a positional argument
            args.insert(len(fixed), v)
        else:
            args += [opt, v]
    return name, args


_DURATION_OPTIONS = {"--duration", "--timeout"}


def _accepted_numbers_keep_the_rules(args: list[str]) -> None:
    """A command that got to its work took only numbers of the number policy: finite, durations ≤ 24 h, int64."""
    for opt, value in zip(args, args[1:]):
        if not opt.startswith("-"):
            continue
        try:
            x = float(value)
        except ValueError:
            continue  # not a number (a name, a path): other checks
        assert math.isfinite(x), (args, opt, value)
        assert abs(x) <= 2**63, (args, opt, value)
        if opt in _DURATION_OPTIONS:
            assert 0 < x <= 86_400, (args, opt, value)


def _tree(folder: Path) -> dict[str, tuple[int, int, int]]:
    out = {}
    for p in sorted(folder.rglob("*")):
        st_ = p.lstat()
        out[str(p.relative_to(folder))] = (st_.st_size, st_.st_mtime_ns, st_.st_ino)
    return out


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory, recording: bytes) -> Path:
    """The files the command lines name (relative paths: the commands run in this folder)."""
    from mcap.writer import Writer

    d = tmp_path_factory.mktemp("work")
    (d / "in.mcap").write_bytes(recording)
    (d / "link.png").symlink_to(d / "in.mcap")
    os.link(d / "in.mcap", d / "hard.csv")
    (d / "rig.toml").write_text(RIG_TEXT)
    (d / "cfg.toml").write_text((ROOT / "configs" / "paper-cosine.toml").read_text().replace(
        'rig = "../hal/sim.toml"', f'rig = "{ROOT / "hal" / "sim.toml"}"'))
    (d / "spec.toml").write_text(f'run = "{d / "cfg.toml"}"\nduration_s = 0.01\n')
    for name in ("exists.png", "exists.csv", "exists.toml"):
        (d / name).write_bytes(b"precious")
    (d / "folder").mkdir()
    with (d / "foreign.mcap").open("wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/puncture/sample", "json", w.register_schema("other/Msg", "jsonschema", b"{}"))
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    return d


@settings(max_examples=50 * _SCALE, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@seed(SEED)
@given(line=_command_lines())
def test_every_command_with_random_options(line: tuple[str, list[str]], workdir: Path, no_work: None,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    name, args = line
    monkeypatch.chdir(workdir)
    before = _tree(workdir)
    res = invoke(args, HANG_S)
    accepted = isinstance(res.exception, _Accepted)
    if res.exception is not None and not accepted and not isinstance(res.exception, SystemExit):
        raise AssertionError(f"{args}: uncaught {res.exception!r}") from res.exception
    assert "Traceback" not in res.output, (args, res.output)
    if accepted:
        _accepted_numbers_keep_the_rules(args)
        return
    assert res.exit_code in DOCUMENTED, (args, res.exit_code, res.output)
    if res.exit_code != 0:
        errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
        usage = "Usage:" in res.output  # click's own parse errors (not a number at all, a missing value)
        assert len(errors) == 1 or (usage and res.exit_code == 2), (args, res.output)
        after = _tree(workdir)
        assert after == before, (args, res.output, set(after) ^ set(before))
    else:
        for created in set(_tree(workdir)) - set(before):  # an accepted command may write its output
            path = workdir / created
            if path.is_file():
                path.unlink()
            elif path.is_dir():
                import shutil

                shutil.rmtree(path)


# --------------------------------------------------------------------------- sweep files
_spec_values = st.one_of(_scalars, st.lists(_scalars, max_size=3).map(lambda xs: "[" + ", ".join(xs) + "]"))
_AXIS_KEYS = ["values", "min", "max", "steps", "scale", "integer"]
_PARAM_KEYS = ["gains.k1", "gains.M_tilde_over_M", "rig.sim.stage.resonance_hz", "impedance.k_d", "rig.sim.substeps",
               "seed", "gains", "x..y", "rig.nope"]


@st.composite
def _spec_text(draw: st.DrawFn) -> str:
    lines = [f'run = "{ROOT / "configs" / "paper-cosine.toml"}"', "duration_s = 0.01"]
    for key in draw(st.lists(st.sampled_from(["duration_s", "seeds", "sampling", "samples", "sampler_seed",
                                              "max_runs", "controllers", "schema_version"]),
                             max_size=3, unique=True)):
        if key == "sampling":
            value = draw(st.sampled_from(['"grid"', '"random"', '"lhs"', '"sobol"', "1"]))
        elif key == "seeds":
            value = draw(st.one_of(_spec_values, st.builds(lambda c, s: f"{{count = {c}, start = {s}}}",
                                                           _numbers, _numbers)))
        else:
            value = draw(_spec_values)
        lines = [ln for ln in lines if not ln.startswith(key + " ")] + [f"{key} = {value}"]
    for param in draw(st.lists(st.sampled_from(_PARAM_KEYS), max_size=3, unique=True)):
        lines.append(f'[params."{param}"]')
        for ak in draw(st.lists(st.sampled_from(_AXIS_KEYS), min_size=1, max_size=3, unique=True)):
            if ak == "steps":
                v = draw(st.one_of(st.integers(min_value=-2, max_value=10**6).map(str), _scalars))
            else:
                v = draw(_spec_values)
            lines.append(f"{ak} = {v}")
    return "\n".join(lines) + "\n"


@settings(max_examples=40 * _SCALE, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@seed(SEED)
@given(text=_spec_text())
def test_sweep_files(tmp_path: Path, text: str) -> None:
    """A sweep file of random keys and values: a plan within max_runs, or exit 2 naming the file; never a hang."""
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    before = _tree(tmp_path)
    args = ["sweep", str(spec), "--dry-run", "--json"]
    res = invoke(args, HANG_S)
    _assert_exit_0_or_one_line_2(res, args)
    assert _tree(tmp_path) == before
    if res.exit_code == 2:
        assert str(spec) in res.output, res.output
    else:  # an accepted sweep keeps the number policy
        info = json.loads(res.stdout)
        from puncture_rt.apps.sweep.spec import load_spec

        sp = load_spec(spec)
        assert 1 <= info["runs"] <= sp.max_runs
        assert sp.duration_s is None or 0 < sp.duration_s <= 86_400, text
        seeds = sp.seed_list
        assert all(type(x) is int and 0 <= x < 2**63 for x in seeds), text


# --------------------------------------------------------------------------- recordings of other tools
_TOPICS = ["/puncture/sample", "/puncture/event", "/camera/image", "/tf", ""]
_SCHEMAS = [("puncture_rt/msg/Sample", "ros2msg"), ("puncture_rt/msg/Event", "ros2msg"), ("other/Msg", "jsonschema"),
            ("", ""), ("sensor_msgs/msg/Image", "ros2msg")]


@settings(max_examples=15 * _SCALE, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@seed(SEED)
@given(channels=st.lists(st.tuples(st.sampled_from(_TOPICS), st.sampled_from(_SCHEMAS),
                                   st.sampled_from(["cdr", "json", "protobuf", ""]),
                                   st.binary(max_size=64), st.binary(max_size=200)), min_size=0, max_size=3))
def test_recordings_of_other_tools(tmp_path: Path, channels: list[tuple[str, tuple[str, str], str, bytes, bytes]]
                                   ) -> None:
    """Any MCAP: replay metrics/export/plot refuse it in one line (no file written) unless it is a recording of ours."""
    from mcap.writer import Writer

    p = tmp_path / "x.mcap"
    with p.open("wb") as f:
        w = Writer(f)
        w.start()
        for topic, (schema, enc), msg_enc, schema_data, data in channels:
            cid = w.register_channel(topic, msg_enc, w.register_schema(schema, enc, schema_data))
            w.add_message(cid, log_time=1, data=data, publish_time=1)
        w.finish()
    rec_ok = None
    try:
        rec_ok = read_recording(p)
    except Exception:  # noqa: BLE001 - refused by the reader: every command must refuse it too
        pass
    ours = rec_ok is not None and rec_ok.foreign is None
    for cmd in (["metrics"], ["export", "--csv", str(tmp_path / "o.csv")], ["plot", "--out", str(tmp_path / "o.png")]):
        args = ["replay", cmd[0], str(p), *cmd[1:]]
        res = invoke(args, HANG_S)
        _assert_exit_0_or_one_line_2(res, args)
        if not ours:
            assert res.exit_code == 2, (args, res.output)
            assert not (tmp_path / "o.csv").exists() and not (tmp_path / "o.png").exists()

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
import re
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner, Result

from puncture_rt.cli.main import app
from puncture_rt.config.loading import resolve
from puncture_rt.recording.reader import read_recording
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.recording.writer import McapRecorder

ROOT = Path(__file__).resolve().parent.parent
runner = CliRunner()
#: CI explores the same examples every run (a merge is not blocked by a new random find);
#: a developer's run draws new ones. PUNCTURE_RT_PROPERTY_SCALE=10 explores ten times more.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
_SCALE = max(1, int(os.environ.get("PUNCTURE_RT_PROPERTY_SCALE", "1")))
SETTINGS = settings(max_examples=50 * _SCALE, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
HANG_S = 30


@contextmanager
def _no_hang(seconds: int = HANG_S) -> Iterator[None]:
    """Fail (instead of hanging the suite) when the block runs longer than ``seconds``."""
    def _alarm(_sig: int, _frame: object) -> None:
        raise TimeoutError(f"no answer within {seconds} s: a hang")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _invoke(args: list[str]) -> Result:
    with _no_hang():
        return runner.invoke(app, args)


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
@given(kind=st.sampled_from(["run", "rig"]), line_no=st.integers(min_value=0, max_value=10_000), value=toml_values)
def test_file_values(tmp_path: Path, kind: str, line_no: int, value: str) -> None:
    """One value of a run file (cell-puncture.toml) or rig file (sim.toml) replaced, through `config check`."""
    f = tmp_path / f"{kind}.toml"
    f.write_text(_mutate(RUN_TEXT if kind == "run" else RIG_TEXT, line_no, value), encoding="utf-8")
    args = ["config", "check", str(f)]
    res = _invoke(args)
    _assert_exit_0_or_one_line_2(res, args)
    if res.exit_code == 2:
        assert str(f) in res.output
    else:
        run_file, rig_file = (f, None) if kind == "run" else (None, f)
        _accepted_correctly(run_file, rig_file)
        if kind == "run" or "nidaq" not in f.read_text():
            sim = ["simulate", *([str(run_file)] if run_file else []), *(["--rig", str(rig_file)] if rig_file else []),
                   "--duration", "0.005"]
            res = _invoke(sim)
            _assert_exit_0_or_one_line_2(res, sim)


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
@given(key=st.sampled_from(_set_keys()), value=toml_values)
def test_set_values(key: str, value: str) -> None:
    """``simulate --set key=value``: exit 2 with one line, or a short run that completes."""
    override = f"{key}={value}"
    args = ["simulate", "--duration", "0.002", "--set", override, "--set", "telemetry.enabled=false"]
    res = _invoke(args)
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
@given(muts=_mutations)
def test_mcap_byte_mutations(tmp_path: Path, recording: bytes, muts: list[tuple[str, float, int, int]]) -> None:
    p = tmp_path / "m.mcap"
    p.write_bytes(_apply(recording, muts))
    args = ["replay", "info", str(p), "--json"]
    res = _invoke(args)
    _assert_exit_0_or_one_line_2(res, args)
    if res.exit_code == 0:
        info = json.loads(res.stdout)
        assert info["samples"] <= 3000 + 64 * 4
        rec = read_recording(p)
        if len(rec.samples) < 3000 and not rec.truncated:
            assert rec.problems, "samples went missing without a problem being reported"
    for extra in (["metrics", str(p)], ["export", str(p), "--csv", str(tmp_path / "o.csv"), "--force"]):
        res = _invoke(["replay", *extra])
        _assert_exit_0_or_one_line_2(res, extra)

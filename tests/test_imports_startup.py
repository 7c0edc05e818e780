"""The warm start-up's import path: what a first short ``simulate`` must not import.

A fresh process imports :mod:`puncture_rt.run.clocks.lockstep`, loads configs/paper-cosine.toml
and runs a 10 ms simulate without recording (the start-up of scripts/bench_sim.py); then
no module made lazy for it, and no heavy dependency that path does not use, may be in
``sys.modules``. A top-level import of any of them anywhere on that path fails this test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import puncture_rt
from puncture_rt.core.compile import aot as _aot

ROOT = Path(__file__).resolve().parents[1]

#: made lazy for the start-up (an import inside the function that needs them)
LAZY = (
    "puncture_rt.recording.writer",   # the MCAP writer: simulate imports it only to record
    "puncture_rt.recording.chunk",
)
#: dependencies the first simulate never uses (the CLI, telemetry, recording, plots, tuning, sweeps)
HEAVY = ("typer", "rich", "click", "zenoh", "mcap", "zstandard", "matplotlib", "scipy", "ray", "optuna",
         "cma", "nidaqmx", "foxglove", "pyarrow", "pandas", "hypothesis")

_CHILD = r"""
import json, sys
import puncture_rt
from puncture_rt.run.clocks.lockstep import simulate
from puncture_rt.config.loading import resolve
from puncture_rt.core.compile import jit

res = simulate(resolve(sys.argv[1]), duration_s=0.01, keep_samples=False)
assert res.summary.ticks > 0, res.summary
print(json.dumps({"modules": sorted(sys.modules), "aot": bool(jit.describe()["aot"]),
                  "version_looked_up": "__version__" in vars(puncture_rt)}))
"""


def _child(**env: str) -> dict[str, object]:
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(ROOT / "configs" / "paper-cosine.toml")],
                          env={**os.environ, **env}, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out: dict[str, object] = json.loads(proc.stdout)
    return out


@pytest.mark.parametrize("path", ["interpreted", "compiled"])
def test_first_simulate_imports_nothing_it_does_not_use(path: str) -> None:
    """On either path, a first simulate without recording leaves the lazy and heavy modules unloaded."""
    out = _child(PUNCTURE_RT_JIT="0" if path == "interpreted" else "1")
    mods = set(out["modules"])  # type: ignore[call-overload]
    assert "puncture_rt.run.clocks.lockstep" in mods and "puncture_rt.config.run" in mods
    loaded = sorted(m for m in mods if m in LAZY or m.split(".")[0] in HEAVY)
    assert loaded == [], f"imported on the start-up path: {loaded}"
    assert out["version_looked_up"] is False, "puncture_rt.__version__ was looked up at start-up"
    if path == "compiled" and out["aot"]:
        assert "numba" not in mods and "llvmlite" not in mods


def test_version_is_looked_up_on_first_use() -> None:
    """``puncture_rt.__version__`` and ``from puncture_rt import __version__`` still work, once cached."""
    from puncture_rt import __version__

    assert isinstance(__version__, str) and __version__
    assert puncture_rt.__version__ == __version__ and vars(puncture_rt)["__version__"] == __version__
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        getattr(puncture_rt, "nope")  # noqa: B009


def test_byte_compile_writes_the_package_bytecode(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The ahead-of-time build's byte-compilation writes every module's ``.pyc`` (even when
    ``PYTHONDONTWRITEBYTECODE`` is set), so that a start does not compile sources."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("X = 1\n")
    (pkg / "sub" / "mod.py").write_text("Y = 2\n")
    from puncture_rt.core.compile import aot_build

    monkeypatch.setattr(aot_build, "PACKAGE_ROOT", pkg)
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    aot_build.byte_compile()
    tag = sys.implementation.cache_tag
    assert (pkg / "__pycache__" / f"__init__.{tag}.pyc").is_file()
    assert (pkg / "sub" / "__pycache__" / f"mod.{tag}.pyc").is_file()

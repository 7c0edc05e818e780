"""The compiled path and the interpreted path run the same source and give the same runs.

* Two paths: every controller's 6 s paper-cosine run, compiled (numba, whole blocks of
  ticks in compiled code) in this process and interpreted (``PUNCTURE_RT_JIT=0``, tick
  by tick) in a subprocess, agree to 1e-9 relative in every sample field, with the same
  events.
* Blocks against ticks: on the compiled path, a run in blocks and the same run tick by
  tick (``simulate(..., block=False)``) give bit-identical samples and identical events,
  through phase ends (durations, a force drop), bumpless transfer, a varying load, a
  supervisor trip inside a block, and a ``--duration`` cap.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from puncture_rt import jit
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.loop.lockstep import SimResult, simulate
from puncture_rt.recording.schema import SAMPLE_DTYPE

ROOT = Path(__file__).resolve().parent.parent
COSINE = ROOT / "configs" / "paper-cosine.toml"
ALL = [c.value for c in ControllerName]
_FLOATS = [n for n in SAMPLE_DTYPE.names if SAMPLE_DTYPE[n].kind == "f"]
_INTS = [n for n in SAMPLE_DTYPE.names if SAMPLE_DTYPE[n].kind in "iu"]

needs_jit = pytest.mark.skipif(not jit.ENABLED, reason=f"compiled path off: {jit.REASON}")

_CHILD = r"""
import json, sys
import numpy as np
from puncture_rt import jit
from puncture_rt.config.loading import resolve
from puncture_rt.loop.lockstep import simulate
assert not jit.ENABLED, "the child must run interpreted"
cfg = resolve(sys.argv[1])
out = sys.argv[2]
for name in sys.argv[3:]:
    res = simulate(cfg, controller=name)
    np.save(f"{out}/{name}.npy", res.samples)
    with open(f"{out}/{name}.json", "w") as fh:
        json.dump(res.events, fh)
"""


def _events(res: SimResult) -> list[dict[str, Any]]:
    return json.loads(json.dumps(res.events))


def assert_same_samples(a: np.ndarray, b: np.ndarray, rtol: float) -> None:
    """Integers equal; floats within ``rtol`` of the field's largest magnitude (0: bit-equal)."""
    assert len(a) == len(b)
    for n in _INTS:
        assert np.array_equal(a[n], b[n]), n
    for n in _FLOATS:
        x, y = a[n], b[n]
        assert np.array_equal(np.isnan(x), np.isnan(y)), n
        ok = ~np.isnan(x)
        if rtol == 0.0:
            assert np.array_equal(x[ok], y[ok]), n
            continue
        scale = max(float(np.max(np.abs(x[ok]), initial=0.0)), 1e-300)
        err = float(np.max(np.abs(x[ok] - y[ok]), initial=0.0))
        assert err <= rtol * scale, f"{n}: max |Δ| {err:.3e} > {rtol:g} × {scale:.3e}"


@pytest.fixture(scope="module")
def interpreted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("interp")
    env = {**os.environ, jit.ENV_VAR: "0"}
    subprocess.run([sys.executable, "-c", _CHILD, str(COSINE), str(out), *ALL], env=env, check=True,
                   timeout=600)
    return out


@needs_jit
@pytest.mark.slow
@pytest.mark.parametrize("name", ALL)
def test_compiled_and_interpreted_agree(name: str, interpreted: Path) -> None:
    res = simulate(resolve(COSINE), controller=name)
    ref = np.load(interpreted / f"{name}.npy")
    assert res.summary.final_state == "finished"
    assert len(res.samples) > 60_000
    assert_same_samples(res.samples, ref, 1e-9)
    assert _events(res) == json.loads((interpreted / f"{name}.json").read_text())


_CASES: dict[str, tuple[str, list[str], str | None, float | None]] = {
    "cosine-aretdic": ("paper-cosine.toml", [], None, None),
    "puncture-force-drop": ("cell-puncture.toml", [], None, None),
    "increasing-load": ("paper-cosine.toml", [], "sim-load-increasing.toml", None),
    "force-limit-trip": ("paper-cosine.toml", ["supervisor.force_max_uN=40"], None, None),
    "duration-cap": ("paper-compound.toml", [], None, 1.23),
}


@needs_jit
@pytest.mark.parametrize("case", list(_CASES))
def test_blocks_match_ticks(case: str) -> None:
    file, overrides, rig, duration = _CASES[case]
    cfg = resolve(ROOT / "configs" / file, overrides=overrides, rig_path=ROOT / "hal" / rig if rig else None)
    a = simulate(cfg, duration_s=duration)
    b = simulate(cfg, duration_s=duration, block=False)
    assert a.summary.model_dump(exclude={"wall_s", "realtime_factor"}) == \
        b.summary.model_dump(exclude={"wall_s", "realtime_factor"})
    assert_same_samples(a.samples, b.samples, 0.0)
    assert _events(a) == _events(b)
    if case == "force-limit-trip":
        assert a.summary.fault is not None and a.summary.fault.check == "force_limit"

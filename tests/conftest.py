"""Shared fixtures: the simulated rig is the default everywhere."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# The suite runs on numba's JIT unless told otherwise: some tests compare a kernel with its
# `py_func` or compile callers of their own, which the ahead-of-time kernels cannot offer.
# tasks.py runs the component and loop tests again with PUNCTURE_RT_AOT=1; tests/test_jit.py
# compares the two paths bit for bit.
os.environ.setdefault("PUNCTURE_RT_AOT", "0")


def pytest_sessionstart(session: pytest.Session) -> None:
    """With PUNCTURE_RT_AOT=1 the kernels must be the ahead-of-time ones: a stale module would test the JIT."""
    if os.environ.get("PUNCTURE_RT_AOT") == "1" and os.environ.get("PUNCTURE_RT_JIT", "1") != "0":
        from puncture_rt.core.compile import jit

        if jit.describe()["aot"] is None:
            pytest.exit(f"PUNCTURE_RT_AOT=1 but the kernels are not the ahead-of-time ones: {jit.AOT_REASON}", 2)

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/_plants.py and friends


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip @pytest.mark.hardware tests unless PUNCTURE_RT_HARDWARE=1 says a rig is attached."""
    import os

    if os.environ.get("PUNCTURE_RT_HARDWARE") == "1":
        return
    skip = pytest.mark.skip(reason="no hardware: set PUNCTURE_RT_HARDWARE=1 with a rig attached")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def root() -> Path:
    """The repository root."""
    return ROOT


def tolerant_rig_text() -> str:
    """hal/sim.toml with sensor headroom (:func:`~puncture_rt.config.rig.with_sensor_headroom`), as a file.

    For tests of timing, signals and recording, not control; the CLI tests need a file.

    This shared VM stalls for 1–100 ms, and each stall makes the force spike. Here the
    LK-H022 range and scale and the AE081 scale are widened, so that no stall can flag
    a reading invalid (out of range or at the converter rail) and end the run.
    """
    text = (ROOT / "hal" / "sim.toml").read_text()
    for old, new in (("\nrange_um = 240.0", "\nrange_um = 1000.0"), ("\num_per_V = 25.0", "\num_per_V = 100.0"),
                     ("\nuN_per_V = 200.0", "\nuN_per_V = 5000.0"),
                     ("\nrange_uN = 2000.0", "\nrange_uN = 50000.0")):
        assert old in text, old
        text = text.replace(old, new)
    # one source for the values: the file must describe exactly with_sensor_headroom(the sim rig)
    import tomllib

    from puncture_rt.config.rig import RigConfig, with_sensor_headroom

    assert RigConfig.model_validate(tomllib.loads(text)) == with_sensor_headroom(RigConfig())
    return text


@pytest.fixture
def tolerant_rig(tmp_path: Path) -> Path:
    """A rig file with sensor headroom (see :func:`tolerant_rig_text`)."""
    p = tmp_path / "tolerant.toml"
    p.write_text(tolerant_rig_text())
    return p

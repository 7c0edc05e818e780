"""Shared fixtures: the simulated rig is the default everywhere."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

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

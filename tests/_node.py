"""The Node.js checks' packages (tests/js): installed once from the lock file, or a skip reason."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

JS_DIR = Path(__file__).resolve().parent / "js"


def npm_ready() -> str | None:
    """Install tests/js's locked packages (node_modules is git-ignored); None when ready, else why not."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        return "node/npm not installed: the Foxglove JavaScript check does not run"
    stamp = JS_DIR / "node_modules" / ".package-lock.json"
    if not stamp.exists() or stamp.stat().st_mtime < (JS_DIR / "package-lock.json").stat().st_mtime:
        done = subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=JS_DIR,
                              capture_output=True, text=True, timeout=300)
        if done.returncode != 0:
            return f"npm ci failed in tests/js (registry unreachable?): {done.stderr.strip()[-300:]}"
    return None


def require_node_packages() -> Path:
    """tests/js, ready to run; skips (or fails with PUNCTURE_RT_REQUIRE_NODE=1) otherwise."""
    why = npm_ready()
    if why is not None:
        if os.environ.get("PUNCTURE_RT_REQUIRE_NODE") == "1":
            pytest.fail(why)
        pytest.skip(why)
    return JS_DIR

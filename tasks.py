#!/usr/bin/env python3
"""Set up and run puncture-rt with nothing but Python 3.11+.

    python3 tasks.py demo [ARGS...]   create .venv, install, run `puncture-rt simulate ARGS`
    python3 tasks.py test [PYTEST ARGS...]   create .venv, install with test extras, run the suite
    python3 tasks.py reproduce [ARGS...]     create .venv, install, run `puncture-rt reproduce ARGS`
                                      (regenerates docs/reproduction.md and docs/figures/)
    python3 tasks.py aot [--force]    create .venv, install, compile the kernels ahead of time
                                      (python -m puncture_rt.core.compile.aot_build build; a fast start without numba)
    python3 tasks.py shell            print the venv's activate command

Each step is skipped when already done (the install is redone when pyproject.toml changes).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("PUNCTURE_RT_VENV", ROOT / ".venv"))
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
#: run a second time on the interpreted path by `test`
INTERPRETED_TESTS = ["tests/test_controllers.py", "tests/test_transfer.py", "tests/test_hal_sim.py",
                     "tests/test_hal_drivers.py", "tests/test_hal_rig.py", "tests/test_supervisor.py",
                     "tests/test_references.py", "tests/test_lifecycle.py", "tests/test_simulate.py"]
#: run a third time on the kernels compiled ahead of time (the suite runs on numba's JIT; the
#: other component tests compare kernels with their `py_func`, which only the JIT has)
AOT_TESTS = ["tests/test_transfer.py", "tests/test_hal_drivers.py", "tests/test_hal_rig.py",
             "tests/test_lifecycle.py", "tests/test_simulate.py"]


def _say(msg: str) -> None:
    print(f"[tasks] {msg}", file=sys.stderr, flush=True)


def _ensure_venv(extras: str) -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"puncture-rt needs Python 3.11 or newer; this is {sys.version.split()[0]}")
    if not PY.exists():
        _say(f"creating virtual environment in {VENV}")
        venv.EnvBuilder(with_pip=True, clear=False).create(VENV)
    stamp = VENV / f".installed-{extras or 'base'}"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == want:
        return
    target = f"{ROOT}[{extras}]" if extras else str(ROOT)
    _say(f"installing puncture-rt ({extras or 'runtime only'}) into {VENV}")
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                    "-e", target], check=True)
    stamp.write_text(want)


def _fresh_jit_cache() -> None:
    """Drop numba's cache when any source changed: it does not notice an edited callee in another file."""
    src = ROOT / "src" / "puncture_rt"
    h = hashlib.sha256()
    for f in sorted(src.rglob("*.py")):
        h.update(f.read_bytes())
    stamp = VENV / ".jit-source"
    if stamp.exists() and stamp.read_text() == h.hexdigest():
        return
    for f in [*src.rglob("*.nbi"), *src.rglob("*.nbc")]:
        f.unlink(missing_ok=True)
    stamp.write_text(h.hexdigest())


def _build_aot(*extra: str) -> bool:
    """Compile the kernels ahead of time (skipped when built from these sources); whether it worked.

    The extension module starts in a fraction of the time numba's JIT needs (no numba
    import); without it the package uses the JIT, and says so.
    """
    probe = subprocess.run([str(PY), "-m", "puncture_rt.core.compile.aot_build", "status"], cwd=ROOT, capture_output=True, text=True)
    if probe.returncode == 0 and '"fresh": true' in probe.stdout and "--force" not in extra:
        return True
    _say("compiling the kernels ahead of time (numba.pycc; once per source change)")
    rc = subprocess.run([str(PY), "-m", "puncture_rt.core.compile.aot_build", "build", *extra], cwd=ROOT,
                        env={**os.environ, "PUNCTURE_RT_AOT": "0"}).returncode
    return rc == 0


def main(argv: list[str]) -> int:
    """Dispatch a task."""
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    task, rest = argv[0], argv[1:]
    if task == "demo":
        _ensure_venv("plot")
        _fresh_jit_cache()
        _build_aot()
        return subprocess.run([str(BIN / "puncture-rt"), "simulate", *rest]).returncode
    if task == "test":
        _ensure_venv("test")
        _fresh_jit_cache()
        # compile the hot path once, so the suite's subprocesses load it from numba's cache
        _say("compiling the hot path (numba, cached after the first time)")
        subprocess.run([str(PY), "-c", "from puncture_rt.run.clocks.lockstep import warm_up; warm_up()"], cwd=ROOT,
                       check=True, env={**os.environ, "PUNCTURE_RT_AOT": "0"})
        # then the same kernels ahead of time, from the cache just filled (tests/test_jit.py compares the two)
        if not _build_aot():
            _say("the ahead-of-time build failed (see above)")
            return 1
        rc = subprocess.run([str(PY), "-m", "pytest", "-q", *rest], cwd=ROOT).returncode
        if rc == 0 and not rest:
            # the same source, interpreted: the component and loop tests once more with PUNCTURE_RT_JIT=0
            _say("the interpreted path (PUNCTURE_RT_JIT=0)")
            rc = subprocess.run([str(PY), "-m", "pytest", "-q", *INTERPRETED_TESTS], cwd=ROOT,
                                env={**os.environ, "PUNCTURE_RT_JIT": "0"}).returncode
        if rc == 0 and not rest:
            _say("the kernels compiled ahead of time (PUNCTURE_RT_AOT=1)")
            rc = subprocess.run([str(PY), "-m", "pytest", "-q", *AOT_TESTS], cwd=ROOT,
                                env={**os.environ, "PUNCTURE_RT_AOT": "1", "PUNCTURE_RT_AOT_CHECK": "1"}).returncode
        if rc == 0:
            _say("type check (mypy)")
            rc = subprocess.run([str(PY), "-m", "mypy", "src/puncture_rt"], cwd=ROOT).returncode
        return rc
    if task == "reproduce":
        _ensure_venv("plot")
        _fresh_jit_cache()
        _build_aot()
        return subprocess.run([str(BIN / "puncture-rt"), "reproduce", "--root", str(ROOT), *rest]).returncode
    if task == "aot":
        # whichever install is there already (test, plot or runtime only); else the runtime only
        have = sorted(VENV.glob(".installed-*"))
        _ensure_venv(have[0].name.removeprefix(".installed-").replace("base", "") if have else "")
        _fresh_jit_cache()
        return 0 if _build_aot(*rest) else 1
    if task == "shell":
        _ensure_venv("test")
        print(f"source {BIN / 'activate'}")
        return 0
    print(f"unknown task {task!r}; try: demo, test, reproduce, aot, shell", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

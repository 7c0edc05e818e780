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
import time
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


#: the main pass's pytest-xdist workers: two, or one on a single-CPU host (PUNCTURE_RT_TEST_WORKERS overrides)
_WORKERS = ["-n", os.environ.get("PUNCTURE_RT_TEST_WORKERS", str(min(2, os.cpu_count() or 1))), "--dist", "loadgroup"]


def _say(msg: str) -> None:
    print(f"[tasks] {msg}", file=sys.stderr, flush=True)


def _ensure_venv(extras: str) -> None:
    """Create ``.venv`` and install the package with ``extras`` (skipped when done for this pyproject.toml).

    The install goes through uv (itself a wheel from PyPI, installed into the venv first):
    it resolves and unpacks the dependencies several times faster than pip, which spends
    most of a fresh install byte-compiling site-packages one file at a time. When uv cannot
    be had, pip installs as before.
    """
    if sys.version_info < (3, 11):
        sys.exit(f"puncture-rt needs Python 3.11 or newer; this is {sys.version.split()[0]}")
    if not PY.exists():
        _say(f"creating virtual environment in {VENV}")
        _create_venv()
    stamp = VENV / f".installed-{extras or 'base'}"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == want:
        return
    target = f"{ROOT}[{extras}]" if extras else str(ROOT)
    _say(f"installing puncture-rt ({extras or 'runtime only'}) into {VENV}")
    uv = BIN / "uv"
    if not uv.exists():
        _venv_pip()
        subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "uv"],
                       check=False)
    done = uv.exists() and subprocess.run([str(uv), "pip", "install", "--quiet", "--python", str(PY),
                                           "-e", target]).returncode == 0
    if not done:
        if uv.exists():
            _say("uv could not install; trying pip")
        _venv_pip()
        subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                        "-e", target], check=True)
    stamp.write_text(want)


def _create_venv() -> None:
    """A venv with uv in it, without pip when this Python's own pip can put uv there.

    ``ensurepip`` (a venv "with pip") spends 3–6 s here installing a pip that uv makes
    unneeded; pip ≥ 22.3 installs into another interpreter (``--python``). Without a pip
    here, or when that fails, the venv gets its own pip as before.
    """
    venv.EnvBuilder(with_pip=False, clear=False).create(VENV)
    rc = subprocess.run([sys.executable, "-m", "pip", "--python", str(PY), "install", "--quiet",
                         "--disable-pip-version-check", "uv"], stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL).returncode
    if rc != 0 or not (BIN / "uv").exists():
        _venv_pip()


def _venv_pip() -> None:
    """Give the venv its own pip (the fallback installer), when it has none."""
    if subprocess.run([str(PY), "-c", "import pip"], stderr=subprocess.DEVNULL).returncode != 0:
        subprocess.run([str(PY), "-m", "ensurepip", "--upgrade", "--default-pip"], check=True,
                       stdout=subprocess.DEVNULL)


def _installed_extras() -> str | None:
    """The extras of an install already in the venv (the first stamp's), or None when there is none."""
    have = sorted(VENV.glob(".installed-*"))
    return have[0].name.removeprefix(".installed-").replace("base", "") if have else None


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


_AOT_CMD = ["-m", "puncture_rt.core.compile.aot_build"]
#: the ahead-of-time build started in the background by a first ``demo`` (pid, log)
_AOT_PID = VENV / "aot-build.pid"
_AOT_LOG = VENV / "aot-build.log"


def _aot_fresh() -> bool:
    probe = subprocess.run([str(PY), *_AOT_CMD, "status"], cwd=ROOT, capture_output=True, text=True)
    return probe.returncode == 0 and '"fresh": true' in probe.stdout


def _build_aot(*extra: str) -> bool:
    """Compile the kernels ahead of time (skipped when built from these sources); whether it worked.

    The extension module starts in a fraction of the time numba's JIT needs (no numba
    import); without it the package uses the JIT, and says so.
    """
    if _aot_fresh() and "--force" not in extra:
        return True
    _say("compiling the kernels ahead of time (numba.pycc; once per source change, about 45 s)")
    rc = subprocess.run([str(PY), *_AOT_CMD, "build", *extra], cwd=ROOT,
                        env={**os.environ, "PUNCTURE_RT_AOT": "0"}).returncode
    return rc == 0


def _aot_running() -> int | None:
    """The pid of the background build a first ``demo`` started, while it runs."""
    try:
        pid = int(_AOT_PID.read_text())
        os.kill(pid, 0)
    except (OSError, ValueError):
        return None
    return pid


def _aot_in_background() -> None:
    """Start the ahead-of-time build in the background, unless one runs already."""
    if _aot_running() is not None:
        return
    with open(_AOT_LOG, "wb") as log:
        proc = subprocess.Popen([str(PY), *_AOT_CMD, "build"], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                env={**os.environ, "PUNCTURE_RT_AOT": "0"})
    _AOT_PID.write_text(str(proc.pid))


def _demo(rest: list[str]) -> int:
    """``puncture-rt simulate ARGS``; the first plain demo runs interpreted while the kernels compile.

    A first demo from a fresh clone would otherwise wait about 45 s for the ahead-of-time
    build. The interpreted path runs the same source and gives bit-identical samples
    (tests/test_golden.py); the 6 s demo takes a few seconds that way, and the build goes on
    in the background so that the next command starts compiled. A demo with arguments may
    be a long run, which interpreted would take ~100 times longer: it waits for the build.
    """
    env = dict(os.environ)
    if "PUNCTURE_RT_JIT" not in env and not _aot_fresh():
        if not rest:
            _aot_in_background()
            _say(f"the kernels are compiling in the background (about 45 s; log: {_AOT_LOG}); "
                 "this first demo runs interpreted: the same code and the same numbers, slower")
            env["PUNCTURE_RT_JIT"] = "0"
        elif (pid := _aot_running()) is not None:
            _say(f"waiting for the kernels' build that the first demo started (pid {pid}; log: {_AOT_LOG})")
            while _aot_running() is not None:
                time.sleep(0.5)
            _build_aot()  # a no-op when the background build succeeded; else it says why
        else:
            _build_aot()
    return subprocess.run([str(BIN / "puncture-rt"), "simulate", *rest], env=env).returncode


def main(argv: list[str]) -> int:
    """Dispatch a task."""
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    task, rest = argv[0], argv[1:]
    if task == "demo":
        _ensure_venv("plot")
        _fresh_jit_cache()
        return _demo(rest)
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
        # two workers: most tests wait on a subprocess (a `run`, a CLI, a Zenoh peer), so a second
        # worker fills the idle core; tests sharing one resource carry @pytest.mark.xdist_group
        rc = subprocess.run([str(PY), "-m", "pytest", "-q", *(rest or [*_WORKERS, "--durations=20"])],
                            cwd=ROOT).returncode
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
        _ensure_venv(_installed_extras() or "")
        _fresh_jit_cache()
        return 0 if _build_aot(*rest) else 1
    if task == "shell":
        # the venv as it is (any install will do to activate it); the runtime only when there is none
        _ensure_venv(_installed_extras() or "")
        print(f"source {BIN / 'activate'}")
        return 0
    print(f"unknown task {task!r}; try: demo, test, reproduce, aot, shell", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

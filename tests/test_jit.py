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

from puncture_rt.core.compile import jit
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.run.clocks.lockstep import SimResult, simulate
from puncture_rt.core.sample import SAMPLE_DTYPE

ROOT = Path(__file__).resolve().parent.parent
COSINE = ROOT / "configs" / "paper-cosine.toml"
ALL = [c.value for c in ControllerName]
_FLOATS = [n for n in SAMPLE_DTYPE.names if SAMPLE_DTYPE[n].kind == "f"]
_INTS = [n for n in SAMPLE_DTYPE.names if SAMPLE_DTYPE[n].kind in "iu"]

needs_jit = pytest.mark.skipif(not jit.ENABLED, reason=f"compiled path off: {jit.REASON}")

_CHILD = r"""
import json, sys
import numpy as np
from puncture_rt.core.compile import jit
from puncture_rt.config.loading import resolve
from puncture_rt.run.clocks.lockstep import simulate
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
    if name == "tdic":  # the chatter check stops TDIC with the paper's impedance (docs/session.md): same fault both ways
        assert res.summary.fault is not None and res.summary.fault.check == "chatter"
    else:
        assert res.summary.final_state == "finished"
        assert len(res.samples) > 60_000
    assert_same_samples(res.samples, ref, 1e-9)
    assert _events(res) == json.loads((interpreted / f"{name}.json").read_text())


_CASES: dict[str, tuple[str, list[str], str | None, float | None]] = {
    "cosine-aretdic": ("paper-cosine.toml", [], None, None),
    "puncture-force-drop": ("cell-puncture.toml", [], None, None),
    "increasing-load": ("paper-cosine.toml", [], "sim-load-increasing.toml", None),
    "stage-disturbance": ("paper-cosine.toml", [], "sim-dist-force.toml", None),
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


# ---------------------------------------------------------------- the kernels compiled ahead of time

from puncture_rt.core.compile import aot as _aot  # noqa: E402

_AOT_MOD, _AOT_WHY = _aot.load()
needs_aot = pytest.mark.skipif(_AOT_MOD is None, reason=f"no ahead-of-time kernels: {_AOT_WHY} "
                                                        "(python -m puncture_rt.core.compile.aot_build build)")

#: runs on one path in a child: every controller's 6 s paper-cosine run in blocks, the
#: first 0.5 s tick by tick (the one-call tick of ``run``), a run with a sim fault (the
#: HAL's read and write from Python around body_core), a force-drop puncture and a
#: supervisor trip; then 3000 closed-loop ``Controller.step`` calls from Python.
_PATH_CHILD = r"""
import json, sys
import numpy as np
from puncture_rt.core.compile import jit
from puncture_rt.config.loading import resolve
from puncture_rt.blocks.controllers.laws import make_controller
from puncture_rt.run.clocks.lockstep import simulate
from puncture_rt.blocks.references.sequence import PhaseSequence
want, root, out = sys.argv[1], sys.argv[2], sys.argv[3]
d = jit.describe()
assert d["compiled"] and (d["aot"] is not None) == (want == "aot"), d
cos = resolve(f"{root}/configs/paper-cosine.toml")
# the session checks stop TDIC within ms (its 99 % saturation, issue 19); the paths are
# compared over whole runs, so they are off here
classic = resolve(f"{root}/configs/paper-cosine.toml", overrides=[
    "supervisor.saturation_share_max=1.0", "supervisor.chatter_max_V=1e9",
    "supervisor.force_error_max_uN=1e9", "supervisor.k_hat_max_um_s2=1e12"])
runs = {}
for name in sys.argv[4:]:
    runs[f"{name}-blocks"] = simulate(classic, controller=name)
    runs[f"{name}-ticks"] = simulate(classic, controller=name, duration_s=0.5, block=False)
    seqn = PhaseSequence(cos.run.scenario, cos.run.impedance)
    ctl = make_controller(name, cos.run.gains, seqn.phases[0].impedance)
    rows = []
    x = 0.0
    for k in range(3000):
        f = 40.0 * np.sin(k * 1e-3) + 0.5 * x
        o = ctl.step(x, f, 5.0 * np.sin(k * 2e-3), 0.01 * np.cos(k * 2e-3), -1e-5 * np.sin(k * 2e-3), 30.0)
        u = max(-10.0, min(10.0, o.u_V))
        ctl.applied(u)
        x += 0.05 * u
        rows.append([o.u_V, o.s, o.sigma, o.k_hat, o.H_hat, o.Xi])
    np.save(f"{out}/{name}-step.npy", np.array(rows))
faulty = resolve(None, overrides=['faults=[{kind="force_offset", at_s=0.2, duration_s=0.3, value=3.0}]'])
runs["fault"] = simulate(faulty, duration_s=1.0, block=False)
runs["puncture"] = simulate(resolve(f"{root}/configs/cell-puncture.toml"))
runs["trip"] = simulate(resolve(f"{root}/configs/paper-cosine.toml", overrides=["supervisor.force_max_uN=40"]))
for k, res in runs.items():
    np.save(f"{out}/{k}.npy", res.samples)
    with open(f"{out}/{k}.json", "w") as fh:
        json.dump({"events": res.events, "final": res.summary.final_state}, fh)
print(json.dumps(sorted(sys.modules)))
"""


def _run_path(want: str, out: Path) -> list[str]:
    # the ahead-of-time child checks every call's arguments against its export's signature
    env = {**os.environ, jit.ENV_VAR: "1", _aot.ENV_VAR: "1" if want == "aot" else "0",
           _aot.CHECK_VAR: "1" if want == "aot" else "0"}
    proc = subprocess.run([sys.executable, "-c", _PATH_CHILD, want, str(ROOT), str(out), *ALL], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    mods: list[str] = json.loads(proc.stdout)
    return mods


@pytest.fixture(scope="module")
def two_paths(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list[str]]:
    a, j = tmp_path_factory.mktemp("aot"), tmp_path_factory.mktemp("jit")
    mods = _run_path("aot", a)
    _run_path("jit", j)
    return a, j, mods


@needs_jit
@needs_aot
def test_aot_and_jit_agree_bit_for_bit(two_paths: tuple[Path, Path, list[str]]) -> None:
    """The ahead-of-time kernels compute what numba's JIT computes, bit for bit, on every kernel path."""
    a, j, _ = two_paths
    names = sorted(p.stem for p in j.glob("*.npy"))
    assert len(names) == 3 * len(ALL) + 3
    for n in names:
        x, y = np.load(a / f"{n}.npy"), np.load(j / f"{n}.npy")
        if x.dtype.names:
            assert len(x) > 100, n
            assert_same_samples(x, y, 0.0)
            assert json.loads((a / f"{n}.json").read_text()) == json.loads((j / f"{n}.json").read_text()), n
        else:
            assert x.shape == y.shape and np.array_equal(x, y, equal_nan=True), n
    assert json.loads((a / "trip.json").read_text())["final"] != "finished"


@needs_aot
def test_aot_path_does_not_import_numba(two_paths: tuple[Path, Path, list[str]]) -> None:
    """Import, simulate and step on the ahead-of-time path: numba and llvmlite are never loaded."""
    mods = two_paths[2]
    assert "puncture_rt.run.clocks.lockstep" in mods
    assert not [m for m in mods if m.split(".")[0] in ("numba", "llvmlite")]


def test_source_key_follows_every_source(tmp_path: Path) -> None:
    """The key changes with any byte of any package source, and not with where the tree lies."""
    import shutil

    pkg = _aot.PACKAGE_ROOT
    copy = tmp_path / "puncture_rt"
    shutil.copytree(pkg, copy, ignore=shutil.ignore_patterns("__pycache__", "_aot_kernels_*"))
    assert _aot.source_key(copy) == _aot.source_key(pkg)
    f = copy / "blocks" / "references" / "trajectory.py"
    f.write_text(f.read_text() + "\n")
    assert _aot.source_key(copy) != _aot.source_key(pkg)


@needs_aot
def test_stale_module_is_refused(tmp_path: Path) -> None:
    """A module built from other sources is never imported: the JIT is used, and the reason said once."""
    import shutil

    pkg = _aot.PACKAGE_ROOT
    copy = tmp_path / "puncture_rt"
    shutil.copytree(pkg, copy, ignore=shutil.ignore_patterns("__pycache__"))
    child = "import json; from puncture_rt.core.compile import jit; print(json.dumps(jit.describe()))"
    env = {**os.environ, "PYTHONPATH": str(tmp_path), jit.ENV_VAR: "1", _aot.ENV_VAR: "1"}
    env.pop("PUNCTURE_RT_AOT_HINTED", None)  # said once per run: this child is a run of its own
    fresh = subprocess.run([sys.executable, "-c", child], env=env, capture_output=True, text=True, cwd=tmp_path,
                           timeout=120)
    assert fresh.returncode == 0, fresh.stderr
    assert json.loads(fresh.stdout)["aot"] == _AOT_MOD.__name__.rsplit(".", 1)[-1]  # type: ignore[union-attr]
    assert fresh.stderr == ""
    k = copy / "blocks" / "controllers" / "kernel.py"
    k.write_text(k.read_text().replace("    u = pr[P_M] * (q - comp - k * sign(s))",
                                       "    u = 2.0 * pr[P_M] * (q - comp - k * sign(s))"))
    stale = subprocess.run([sys.executable, "-c", child], env=env, capture_output=True, text=True, cwd=tmp_path,
                           timeout=120)
    assert stale.returncode == 0, stale.stderr
    d = json.loads(stale.stdout)
    assert d["compiled"] and d["aot"] is None and "built from other sources" in d["aot_reason"]
    assert stale.stderr.count("built from other sources") == 1
    mod, why = _aot.load("0" * 16)
    assert mod is None and "other sources" in why


def test_a_kernel_without_a_known_signature_fails_the_build() -> None:
    """An argument whose ahead-of-time type is unknown stops the build (no partial module), naming it."""
    def kernel(st: Any, mystery: Any) -> float:
        return 0.0

    from puncture_rt.core.compile import aot_build

    with pytest.raises(aot_build.BuildError, match="'st'.*'Any'"):
        aot_build._signature(kernel, None)


@needs_aot
def test_checked_calls_refuse_what_the_bare_exports_would_misread() -> None:
    """With PUNCTURE_RT_AOT_CHECK=1 a list, a strided view or a wrong dtype is a TypeError naming the kernel."""
    child = r"""
import numpy as np
from puncture_rt.core.compile import jit
from puncture_rt.blocks.controllers import kernel as K
assert jit.describe()["aot"]
pr = np.zeros(K.PARAMS_SIZE)
st = np.zeros(2 * K.STATE_SIZE)
K.controller_applied(st[:K.STATE_SIZE], pr, 5.0)  # a contiguous float64 view: fine
for bad in ([0.0] * K.STATE_SIZE, st[::2], np.zeros(K.STATE_SIZE, dtype=np.int64), np.zeros((2, K.STATE_SIZE))):
    try:
        K.controller_applied(bad, pr, 5.0)
    except TypeError as exc:
        assert "controllers.kernel.controller_applied: argument 0" in str(exc), exc
    else:
        raise SystemExit(f"accepted {type(bad).__name__}")
try:
    K.controller_applied(st[:K.STATE_SIZE], pr, "5")
except TypeError as exc:
    assert "argument 2 must be f8" in str(exc), exc
else:
    raise SystemExit("accepted a str")
print("ok")
"""
    env = {**os.environ, jit.ENV_VAR: "1", _aot.ENV_VAR: "1", _aot.CHECK_VAR: "1"}
    proc = subprocess.run([sys.executable, "-c", child], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


#: a child that simulates 30 s in lockstep blocks while another thread wakes every 0.2 ms, and
#: counts the wake-ups that happened inside ``lockstep_block`` calls: none while it holds the GIL
_GIL_CHILD = r"""
import json, threading, time
from puncture_rt.tick import compose, kernel
from puncture_rt.core.compile import jit
from puncture_rt.config.loading import resolve
from puncture_rt.run.clocks.lockstep import simulate
woke, stop = [0], [False]
def other():
    while not stop[0]:
        time.sleep(0.0002)
        woke[0] += 1
real = kernel.BUILTIN.lockstep_block
seen = {"calls": 0, "woke_inside": 0}
def counted(*args):
    before = woke[0]
    out = real(*args)
    seen["woke_inside"] += woke[0] - before
    seen["calls"] += 1
    return out
compose.BUILTIN = kernel.BUILTIN._replace(lockstep_block=counted)
cfg = resolve(None)
simulate(cfg, duration_s=0.05, keep_samples=False)
threading.Thread(target=other, daemon=True).start()
simulate(cfg, duration_s=30.0, keep_samples=False)
stop[0] = True
print(json.dumps({**seen, "path": jit.describe()}))
"""


@pytest.mark.parametrize("path", ["jit", pytest.param("aot", marks=needs_aot)])
def test_the_lockstep_block_releases_the_gil(path: str) -> None:
    """While a block runs (milliseconds), another thread (the recorder's writer) runs Python (issue 23).

    Both paths: numba's JIT (``njit(nogil=True)``) and the ahead-of-time export, which
    pycc builds holding the GIL unless the build says otherwise (``aot_build._releasing_gil``).
    The child's 30 s gave 283 (ahead of time) and 284 (JIT) wake-ups inside its 148 calls,
    and 0 on an export built holding the GIL (the build before this one).
    """
    if not jit.ENABLED:
        pytest.skip("interpreted: there is no compiled block")
    env = {**os.environ, jit.ENV_VAR: "1", _aot.ENV_VAR: "1" if path == "aot" else "0"}
    proc = subprocess.run([sys.executable, "-c", _GIL_CHILD], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert bool(seen["path"]["aot"]) == (path == "aot"), seen
    assert seen["calls"] > 0, seen
    # held, it is 0 (a wake-up slips in between the count and the call only if the GIL
    # changes hands in that one line); released, 30 s of blocks (~0.1 s) see dozens
    assert seen["woke_inside"] >= 10, seen


def test_a_per_tick_kernel_keeps_the_gil() -> None:
    # taking the GIL back costs a call ~0.1 µs: not for a kernel called every tick
    from puncture_rt.tick.kernel import sim_tick

    opts = getattr(sim_tick, "targetoptions", None)
    if opts is None:
        pytest.skip("not numba's JIT")
    assert not opts.get("nogil")

"""The README's exit codes, command by command (issue 22 item 4).

0 success (``simulate``: a supervisor fault is a result), 2 bad input, 3 missing driver
or device, 4 a fault (``run``), 5 lost I/O (a write failed part-way). Each row is one
command line and the code it must end with; every row also checks that there is no
traceback (from the exception, not the text), that a refusal is one ``error:`` line,
and that a refusal wrote or changed no file. The rows of the defects issue 22 measured
are marked with ``#22``.
"""

from __future__ import annotations

import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from _cli import invoke, runner
from puncture_rt.cli.main import app

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
from crash_campaign import BASE_SETS, PLUMBING_SETS  # noqa: E402  (the campaign's)

CFG = str(ROOT / "configs" / "paper-cosine.toml")
QUICK = ["--duration", "0.01"]

#: the codes the README documents (130: interrupted by Ctrl-C)
DOCUMENTED = {0, 2, 3, 4, 5, 130}

_SPECS = {
    "ok": "duration_s = 0.01",
    "huge_duration": "duration_s = 1e300",           # 22: OverflowError
    "day_and_more": "duration_s = 90000",            # 22: a 25 h simulation
    "bool_seed": "seeds = [true]",                   # 22: ran as seed 1
    "big_seed": "seeds = [9223372036854775808]",
    "huge_grid": "\n".join(f'[params."gains.{k}"]\nmin = 1.0\nmax = 2.0\nsteps = 10000' for k in ("k1", "k2", "k3")),
    "string_ratio": '[params."gains.M_tilde_over_M"]\nvalues = ["x"]',  # 22: ValueError
    "too_many_samples": 'sampling = "random"\nsamples = 1000000\n[params."gains.k1"]\nmin = 1.0\nmax = 2.0',
}

# (row id, command line, expected exit code); {rec} a recording, {foreign} another tool's MCAP,
# {rig} a rig file, {spec:NAME} a sweep file of _SPECS, {tmp} the test's folder
TABLE: list[tuple[str, list[str], int]] = [
    ("config check ok", ["config", "check", CFG], 0),
    ("config check out_dir", ["config", "check", "{tmp}/proc-out.toml"], 2),  # 22
    ("config schema", ["config", "schema", "--kind", "rig"], 0),
    ("simulate ok", ["simulate", *QUICK], 0),
    ("simulate fault is a result", ["simulate", *QUICK, "--set",
                                    'faults=[{kind="force_nan", at_s=0.002, duration_s=0.002, value=0.0}]'], 0),
    ("simulate duration inf", ["simulate", "--duration", "inf"], 2),
    ("simulate on nidaq", ["simulate", *QUICK, "--rig", str(ROOT / "hal" / "nidaq-example.toml")], 2),
    ("simulate out in /proc", ["simulate", *QUICK, "--out", "/proc/puncture-rt-x/o.mcap"], 2),
    ("simulate out exists", ["simulate", *QUICK, "--out", "{tmp}/exists.mcap"], 2),
    ("run nidaq missing driver", ["run", "--no-rt", *QUICK, "--rig", str(ROOT / "hal" / "nidaq-example.toml")], 3),
    ("run duration nan", ["run", "--no-rt", "--duration", "nan"], 2),
    ("latency-test rate", ["latency-test", "--rate", "1", "--duration", "0.01"], 2),
    ("monitor duration", ["monitor", "--duration", "inf"], 2),
    ("stop rig name", ["stop", "--rig", "../x"], 2),
    ("foxglove port", ["foxglove", "--port", "70000"], 2),
    ("analyze no environment", ["analyze", "steady-state", CFG], 2),
    ("tune duration inf", ["tune", CFG, "--duration", "inf"], 2),  # 22
    ("tune duration 1e300", ["tune", CFG, "--duration", "1e300"], 2),  # 22
    ("tune M inf", ["tune", CFG, "--M", "inf"], 2),  # 22
    ("tune M 1e308", ["tune", CFG, "--M", "1e308"], 2),  # 22
    ("tune seeds 1e12", ["tune", CFG, "--seeds", "1000000000000"], 2),  # 22
    ("tune budget huge", ["tune", CFG, "--budget", "10000000000"], 2),
    ("tune chatter inf", ["tune", CFG, "--chatter-weight", "inf"], 2),  # 22
    ("tune out in /proc", ["tune", CFG, "--out", "/proc/x.toml"], 2),  # 22
    ("tune out is the config", ["tune", "{tmp}/cfg.toml", "--out", "{tmp}/cfg.toml"], 2),
    ("identify ok", ["identify", "--json"], 0),
    ("identify step inf", ["identify", "--step-v", "inf"], 2),  # 22: was 4
    ("identify bias nan", ["identify", "--bias-v", "nan"], 2),  # 22: was 4
    ("identify bias 1000", ["identify", "--bias-v", "1000"], 2),  # 22: was 4
    ("sweep dry-run ok", ["sweep", "{spec:ok}", "--dry-run"], 0),
    ("sweep duration 1e300", ["sweep", "{spec:huge_duration}", "--dry-run"], 2),  # 22
    ("sweep duration 25 h", ["sweep", "{spec:day_and_more}", "--dry-run"], 2),  # 22
    ("sweep seed true", ["sweep", "{spec:bool_seed}", "--dry-run"], 2),  # 22
    ("sweep seed over int64", ["sweep", "{spec:big_seed}", "--dry-run"], 2),
    ("sweep 3 x 10000 grid", ["sweep", "{spec:huge_grid}", "--dry-run"], 2),  # 22: MemoryError after 41 s
    ("sweep string ratio", ["sweep", "{spec:string_ratio}", "--dry-run"], 2),  # 22
    ("sweep too many samples", ["sweep", "{spec:too_many_samples}", "--dry-run"], 2),
    ("sweep workers 0", ["sweep", "{spec:ok}", "--workers", "0"], 2),
    ("sweep plot not a figure", ["sweep", "{spec:ok}", "--plot", "{tmp}/p.mcap"], 2),
    ("reproduce docs in /proc", ["reproduce", "--root", str(ROOT), "--docs", "/proc/x"], 2),  # 22
    ("reproduce workers 0", ["reproduce", "--root", str(ROOT), "--workers", "0"], 2),
    ("replay info", ["replay", "info", "{rec}"], 0),
    ("replay info foreign warns", ["replay", "info", "{foreign}"], 0),
    ("replay metrics", ["replay", "metrics", "{rec}"], 0),
    ("replay metrics foreign", ["replay", "metrics", "{foreign}"], 2),  # 22
    ("replay export foreign", ["replay", "export", "{foreign}", "--csv", "{tmp}/o.csv"], 2),  # 22
    ("replay plot foreign", ["replay", "plot", "{foreign}", "--out", "{tmp}/o.png"], 2),  # 22
    ("replay publish foreign", ["replay", "publish", "{foreign}"], 2),  # 22
    ("replay resimulate foreign", ["replay", "resimulate", "{foreign}"], 2),
    ("replay publish speed", ["replay", "publish", "{rec}", "--speed", "0"], 2),
    ("replay resimulate plot mcap", ["replay", "resimulate", "{rec}", "--plot", "{tmp}/in.mcap"], 2),  # 22
    ("replay resimulate out is rig", ["replay", "resimulate", "{rec}", "--rig", "{rig}", "--out", "{rig}"], 2),  # 22
    ("replay resimulate out exists", ["replay", "resimulate", "{rec}", "--out", "{tmp}/exists.mcap"], 2),  # 22
    ("replay resimulate controller", ["replay", "resimulate", "{rec}", "-c", "pd_x"], 2),  # no such law
    ("replay missing file", ["replay", "metrics", "{tmp}/nope.mcap"], 2),
]


def _state(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.lstat().st_size, p.lstat().st_mtime_ns) for p in sorted(folder.rglob("*"))}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("inputs")
    rec = d / "in.mcap"
    assert runner.invoke(app, ["simulate", *QUICK, "--out", str(rec)]).exit_code == 0
    from mcap.writer import Writer

    foreign = d / "foreign.mcap"
    with foreign.open("wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/camera/image", "json", w.register_schema("other/Image", "jsonschema", b"{}"))
        for i in range(10):
            w.add_message(cid, log_time=i, data=b"{}", publish_time=i)
        w.finish()
    return {"rec": rec, "foreign": foreign}


def _expand(args: list[str], files: dict[str, Path], tmp: Path) -> list[str]:
    out = []
    for a in args:
        if a.startswith("{spec:"):
            spec = tmp / f"{a[6:-1]}.toml"
            spec.write_text(f'run = "{CFG}"\n{_SPECS[a[6:-1]]}\n')
            a = str(spec)
        for key, value in {"tmp": tmp, "rig": tmp / "rig.toml", **files}.items():
            a = a.replace("{" + key + "}", str(value))
        out.append(a)
    return out


def _prepare(tmp: Path, files: dict[str, Path]) -> None:
    shutil.copy(files["rec"], tmp / "in.mcap")
    (tmp / "exists.mcap").write_bytes(b"precious")
    shutil.copy(ROOT / "hal" / "sim.toml", tmp / "rig.toml")
    shutil.copy(CFG, tmp / "cfg.toml")
    (tmp / "proc-out.toml").write_text(f'rig = "{ROOT / "hal" / "sim.toml"}"\n[recording]\nout_dir = "/proc/runs"\n')


@pytest.mark.parametrize("row, args, code", TABLE, ids=[r[0] for r in TABLE])
def test_exit_code(row: str, args: list[str], code: int, files: dict[str, Path], tmp_path: Path) -> None:
    assert code in DOCUMENTED
    _prepare(tmp_path, files)
    argv = _expand(args, files, tmp_path)
    before = _state(tmp_path)
    res = invoke(argv)
    assert res.exception is None or isinstance(res.exception, SystemExit), (row, repr(res.exception))
    assert res.exit_code == code, (row, argv, res.exit_code, res.output)
    if code != 0:
        errors = [ln for ln in res.output.splitlines() if ln.startswith("error:")]
        assert len(errors) == 1, (row, res.output)
        assert _state(tmp_path) == before, (row, "a refusal wrote or changed a file")


def _sets() -> list[str]:
    return [a for s in BASE_SETS for a in ("--set", s)]


def _cli_limited(args: list[str], cwd: Path, fsize: int) -> subprocess.CompletedProcess[str]:
    """The CLI with RLIMIT_FSIZE: a full disk without root (writes past the limit fail with EFBIG)."""
    def _limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    return subprocess.run([sys.executable, "-m", "puncture_rt.cli.main", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300, preexec_fn=_limit, env=dict(os.environ, COLUMNS="200"))


def test_run_exits_4_after_a_fault(tmp_path: Path, tolerant_rig: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "puncture_rt.cli.main", "run", CFG, "--rig", str(tolerant_rig),
                           "--no-rt", "--duration", "0.3", "--out", str(tmp_path / "f.mcap"), "--set",
                           'faults=[{kind="force_nan", at_s=0.1, duration_s=0.05, value=0.0}]',
                           *_sets()],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 4, proc.stderr
    assert "Traceback" not in proc.stderr


def test_run_on_a_full_disk_exits_5_keeps_what_it_has_and_says_so(tmp_path: Path, tolerant_rig: Path) -> None:
    out = tmp_path / "r.mcap"
    # the limit applies to the shared-memory ring too: a small ring (1024 samples) fits under it
    # ~190 B a sample uncompressed: 6 s pass 1.2 MB even when a loaded host skips two periods in three
    # the campaign's plumbing law (ARTDIC): on a loaded host ARETDIC, starved of its periods, can
    # chatter or overshoot the force limit (exit 4) before the disk fills
    proc = _cli_limited(["run", CFG, "--rig", str(tolerant_rig), "--no-rt", "--duration", "6", "--out", str(out),
                         "--set", "loop.ring_capacity=1024", "--set", 'recording.compression="none"',
                         *_sets(), *[a for s in PLUMBING_SETS for a in ("--set", s)]], tmp_path, 1_200_000)
    assert proc.returncode == 5, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    assert "recording incomplete" in proc.stderr and "kept" in proc.stderr and str(out) in proc.stderr, proc.stderr
    assert out.exists() and out.stat().st_size > 0  # run keeps what it has


def test_simulate_on_a_full_disk_exits_5_with_no_file(tmp_path: Path) -> None:
    out = tmp_path / "s.mcap"
    proc = _cli_limited(["simulate", *QUICK, "--out", str(out)], tmp_path, 4096)
    assert proc.returncode == 5, proc.stderr
    assert str(out) in proc.stderr and "Traceback" not in proc.stderr
    assert list(tmp_path.iterdir()) == []

"""The output policy (core/output.py, issue 22 item 1), for the library and every writing command.

An input is never written (symlinks and hard links resolved by device and inode), an
existing file only with --force, the folder is checked before the work starts, a failed
write leaves no partial or empty file (a full disk is simulated with RLIMIT_FSIZE, which
works without root), and every error names the file.
"""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from puncture_rt.cli.main import app
from puncture_rt.core.output import (OutputError, Refusal, WriteFailedError, atomic_output, check_output,
                                     output_problem, same_file, save_figure, write_text)

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
QUICK = ["--duration", "0.01"]
#: generous: only catches a hang, never a timing
HANG_S = 300


def _state(folder: Path) -> dict[str, tuple[int, int, int]]:
    """Every file under ``folder``: (size, mtime_ns, inode), to see that nothing was written or changed."""
    out = {}
    for p in sorted(folder.rglob("*")):
        st = p.lstat()
        out[str(p.relative_to(folder))] = (st.st_size, st.st_mtime_ns, st.st_ino)
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rec = tmp_path_factory.mktemp("rec") / "in.mcap"
    res = runner.invoke(app, ["simulate", *QUICK, "--out", str(rec)])
    assert res.exit_code == 0, res.output
    return rec


# --------------------------------------------------------------------------- the library
def test_same_file_resolves_symlinks_and_hard_links(tmp_path: Path) -> None:
    a = tmp_path / "a.mcap"
    a.write_bytes(b"x")
    (tmp_path / "sym.png").symlink_to(a)
    os.link(a, tmp_path / "hard.png")
    (tmp_path / "other").write_bytes(b"x")
    assert same_file(a, tmp_path / "sym.png") and same_file(a, tmp_path / "hard.png")
    assert not same_file(a, tmp_path / "other")
    for target in ("sym.png", "hard.png"):
        why = output_problem(tmp_path / target, force=True, inputs=[a])
        assert why is not None and why.kind is Refusal.INPUT


@pytest.mark.parametrize("case, kind", [("exists", Refusal.EXISTS), ("dir", Refusal.NOT_FILE),
                                        ("proc", Refusal.FOLDER), ("under_file", Refusal.FOLDER)])
def test_output_problem_kinds(tmp_path: Path, case: str, kind: Refusal) -> None:
    (tmp_path / "f").write_text("keep")
    target = {"exists": tmp_path / "f", "dir": tmp_path, "proc": Path("/proc/puncture-rt-x/o.csv"),
              "under_file": tmp_path / "f" / "o.csv"}[case]
    why = output_problem(target)
    assert why is not None and why.kind is kind, why
    with pytest.raises(OutputError, match=str(target).replace("/", ".")):
        check_output(target)
    assert (tmp_path / "f").read_text() == "keep"


def test_force_replaces_a_file_but_never_an_input(tmp_path: Path) -> None:
    f = tmp_path / "f.txt"
    f.write_text("old")
    write_text(f, "new", force=True)
    assert f.read_text() == "new"
    with pytest.raises(OutputError, match="input"):
        write_text(f, "newer", force=True, inputs=[f])
    assert f.read_text() == "new"


def test_atomic_output_leaves_nothing_after_a_failure(tmp_path: Path) -> None:
    out = tmp_path / "o.csv"
    with pytest.raises(RuntimeError):
        with atomic_output(out) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    out.write_text("previous")
    with pytest.raises(WriteFailedError, match="o.csv"):
        with atomic_output(out, force=True) as tmp:
            raise OSError(28, "No space left on device")
    assert out.read_text() == "previous" and sorted(p.name for p in tmp_path.iterdir()) == ["o.csv"]


def test_atomic_output_keeps_the_usual_file_mode(tmp_path: Path) -> None:
    out = tmp_path / "o.txt"
    write_text(out, "x")
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask


def test_save_figure_refuses_a_name_that_is_no_figure(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match=r"\.png"):
        save_figure(object(), tmp_path / "x.mcap", dpi=10)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- every writing command
def _writers(rec: Path, d: Path) -> dict[str, Callable[[Path], list[str]]]:
    """Command lines that write one file ``target`` (the recording is an input of the replay ones)."""
    return {
        "simulate": lambda t: ["simulate", *QUICK, "--out", str(t)],
        "export": lambda t: ["replay", "export", str(rec), "--csv", str(t)],
        "plot": lambda t: ["replay", "plot", str(rec), "--out", str(t)],
        "resimulate --out": lambda t: ["replay", "resimulate", str(rec), "--out", str(t)],
        "resimulate --plot": lambda t: ["replay", "resimulate", str(rec), "--plot", str(t)],
        "tune": lambda t: ["tune", str(ROOT / "configs" / "paper-cosine.toml"), "--budget", "2",
                           "--duration", "0.01", "--workers", "1", "--out", str(t)],
        "sweep --out": lambda t: ["sweep", str(_spec(d)), "--workers", "1", "--no-plot", "--out", str(t)],
        "sweep --plot": lambda t: ["sweep", str(_spec(d)), "--workers", "1", "--out", str(d / "s.csv"),
                                   "--plot", str(t)],
    }


_SUFFIX = {"simulate": ".mcap", "export": ".csv", "plot": ".png", "resimulate --out": ".mcap",
           "resimulate --plot": ".png", "tune": ".toml", "sweep --out": ".csv", "sweep --plot": ".png"}


def _spec(d: Path) -> Path:
    spec = d / "spec.toml"
    if not spec.exists():
        spec.write_text(f'run = "{ROOT / "configs" / "paper-cosine.toml"}"\nduration_s = 0.01\n')
    return spec


@pytest.mark.parametrize("name", list(_SUFFIX))
def test_every_writer_refuses_an_existing_file_without_force(name: str, recording: Path, tmp_path: Path) -> None:
    target = tmp_path / f"out{_SUFFIX[name]}"
    target.write_bytes(b"precious")
    _spec(tmp_path)
    before = _state(tmp_path)
    res = runner.invoke(app, _writers(recording, tmp_path)[name](target))
    assert res.exit_code == 2, res.output
    assert "exists" in res.output and "--force" in res.output and str(target) in res.output
    assert len(res.output.strip().splitlines()) == 1, res.output
    assert _state(tmp_path) == before


@pytest.mark.parametrize("name", ["export", "plot", "resimulate --out", "resimulate --plot"])
@pytest.mark.parametrize("link", ["symlink", "hardlink"])
def test_no_writer_writes_onto_its_recording_through_a_link(name: str, link: str, recording: Path,
                                                            tmp_path: Path) -> None:
    rec = tmp_path / "in.mcap"
    rec.write_bytes(recording.read_bytes())
    target = tmp_path / f"alias{_SUFFIX[name]}"
    if link == "symlink":
        target.symlink_to(rec)
    else:
        os.link(rec, target)
    before = _state(tmp_path)
    res = runner.invoke(app, [*_writers(rec, tmp_path)[name](target), "--force"])
    assert res.exit_code == 2 and "input" in res.output, res.output
    assert _state(tmp_path) == before


def test_resimulate_never_writes_onto_its_rig_file(recording: Path, tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text((ROOT / "hal" / "sim.toml").read_text())
    before = _state(tmp_path)
    for opt in ("--out", "--plot"):
        res = runner.invoke(app, ["replay", "resimulate", str(recording), "--rig", str(rig), opt, str(rig),
                                  "--force"])
        assert res.exit_code == 2 and "input" in res.output, res.output
    assert _state(tmp_path) == before


def test_resimulate_plot_takes_only_a_figure_name(recording: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["replay", "resimulate", str(recording), "--plot", str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and ".png" in res.output and "Traceback" not in res.output, res.output
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["resimulate --out", "resimulate --plot", "tune", "sweep --out"])
def test_force_overwrites(name: str, recording: Path, tmp_path: Path) -> None:
    target = tmp_path / f"out{_SUFFIX[name]}"
    target.write_bytes(b"old")
    res = runner.invoke(app, [*_writers(recording, tmp_path)[name](target), "--force"])
    assert res.exit_code == 0, res.output
    assert target.read_bytes() != b"old"


@pytest.mark.parametrize("args", [
    ["tune", str(ROOT / "configs" / "paper-cosine.toml"), "--out", "/proc/puncture-rt-x.toml"],
    ["reproduce", "--root", str(ROOT), "--docs", "/proc/puncture-rt-x"],
    ["sweep", "SPEC", "--out", "/proc/puncture-rt-x/r.csv"],
    ["replay", "resimulate", "REC", "--out", "/proc/puncture-rt-x/r.mcap"],
])
def test_an_unwritable_output_is_refused_before_the_work(args: list[str], recording: Path, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import puncture_rt.apps.reproduction
    import puncture_rt.replay.resim
    import puncture_rt.apps.sweep.engine
    import puncture_rt.apps.tuning.identify

    def _work(*_a: object, **_k: object) -> None:
        raise AssertionError("the work started before the output was checked")

    monkeypatch.setattr(puncture_rt.apps.tuning.identify, "identify", _work)
    monkeypatch.setattr(puncture_rt.apps.reproduction, "reproduce", _work)
    monkeypatch.setattr(puncture_rt.apps.sweep.engine, "make_runner", _work)
    monkeypatch.setattr(puncture_rt.replay.resim, "resimulate", _work)
    args = [str(_spec(tmp_path)) if a == "SPEC" else str(recording) if a == "REC" else a for a in args]
    res = runner.invoke(app, args)
    assert res.exit_code == 2, (res.output, res.exception)
    assert "/proc/puncture-rt-x" in res.output and len(res.output.strip().splitlines()) == 1, res.output


def _limited(args: list[str], cwd: Path, limit_bytes: int) -> subprocess.CompletedProcess[str]:
    """Run the CLI with RLIMIT_FSIZE (a full disk without root: writes past it fail with EFBIG)."""
    def _limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    env = dict(os.environ, COLUMNS="200")
    return subprocess.run([sys.executable, "-m", "puncture_rt.cli.main", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=HANG_S, preexec_fn=_limit)


@pytest.mark.parametrize("name", ["simulate", "export", "plot", "resimulate --out", "tune", "sweep --out"])
def test_a_full_disk_leaves_no_partial_file_and_names_it(name: str, recording: Path, tmp_path: Path) -> None:
    target = tmp_path / f"out{_SUFFIX[name]}"
    _spec(tmp_path)
    before = _state(tmp_path)
    # tune's patch and a one-run table are small: a limit of 64 bytes fails them, the others at 4 KiB
    limit = 64 if name in ("tune", "sweep --out") else 4096
    proc = _limited(_writers(recording, tmp_path)[name](target), tmp_path, limit)
    assert proc.returncode == 5, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and str(target) in proc.stderr, proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, proc.stderr
    assert _state(tmp_path) == before, "a partial or temporary file was left behind"

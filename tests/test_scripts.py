"""Every script under ``scripts/`` runs: each with its smallest arguments, as a user would start it.

A smoke test, not a benchmark: no figure is checked (the scripts' figures are only meaningful
on a quiet host), only that the script exits 0 and prints the JSON it promises. A new script
must be added to :data:`SMOKE` (a test checks that every script is listed). Scripts that take
longer than a few seconds even with their smallest arguments (a real-time run, subprocesses,
a process pool) carry ``slow``; none is skipped.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from _hang import HANG_S

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"


@dataclass(frozen=True)
class Smoke:
    """How to start one script small: its arguments (``{tmp}`` is a scratch directory)."""

    args: tuple[str, ...]
    #: stdout is one JSON document
    prints_json: bool = True
    #: takes more than a few seconds even so (why, in ``why_slow``)
    why_slow: str = ""
    #: only ``--help`` runs here, for this stated reason (the script cannot be made small)
    help_only: str = ""


SMOKE: dict[str, Smoke] = {
    "bench_ab.py": Smoke(("--ref", ".", "--rounds", "1", "--repeat", "1"),
                         why_slow="two bench_sim children (this tree against itself)"),
    "bench_controllers.py": Smoke(("--rounds", "2", "--batch", "10")),
    "bench_dispatch.py": Smoke(("--duration", "0.05", "--repeat", "1"),
                               why_slow="compiles a copy of the tick without the law dispatch"),
    "bench_floor.py": Smoke(("--repeat", "1"), why_slow="compiles the per-tick floor kernels"),
    "bench_loop.py": Smoke(("--duration", "0.2", "--rates", "10000", "--paths", "compiled", "--no-rt",
                            "--no-cyclictest", "--no-c"), why_slow="a real-time run in a child process"),
    "bench_nidaq.py": Smoke(("--cycles", "100", "--blocks", "1")),
    "bench_recording.py": Smoke(("--samples", "1000", "--blocks", "20", "--compressions", "none", "--repeat", "1")),
    "bench_sim.py": Smoke(("--repeat", "1", "--paths", "compiled", "--no-startup"),
                          why_slow="each measurement runs in a child process"),
    "bench_telemetry.py": Smoke(("--duration", "0.2"), why_slow="starts a subscriber process"),
    "check_interop.py": Smoke(("--duration", "0.05"), why_slow="decodes with three decoders, one in node"),
    "crash_campaign.py": Smoke(("--only", "zenoh", "--kills", "0", "--stops", "0"),
                               why_slow="each trial is a CLI subprocess"),
    "disturbance_study.py": Smoke(("--seeds", "1", "--workers", "1"),
                                  why_slow="every law on each disturbance rig, 6 s each"),
    "first_result.py": Smoke((), prints_json=False,
                             help_only="clones the repository and installs a fresh venv from the registry "
                                       "(minutes, network): its smallest run is the whole first-user path"),
    "perf_table.py": Smoke(("--sim-json", "{tmp}/sim.json", "--loop-json", "{tmp}/loop.json", "--no-write", "--json")),
    "reproduce.py": Smoke(("--only", "puncture", "--seeds", "1", "--workers", "1", "--no-figures",
                           "--docs", "{tmp}/docs"), why_slow="simulates every controller on two rigs"),
    "session_table.py": Smoke(("--embryos", "1")),
    "session_study.py": Smoke(("--duration", "8", "--laws", "aretdic", "--trajectories", "cosine", "--rigs",
                               "default", "--adaptations", "projection", "--workers", "1")),
    "sizes.py": Smoke(()),
    "soak.py": Smoke(("--minutes", "0.005", "--every", "0.1"), why_slow="a real run: loop and I/O process"),
    "stability_map.py": Smoke(("--duration", "0.05", "--ratios", "1.0", "--gains", "1.0", "--controllers",
                               "artdic", "--workers", "1")),
    "stall_replay.py": Smoke(("--duration", "0.2", "--trials", "1", "--controllers", "artdic")),
    "study_aretdic.py": Smoke(("--duration", "0.05",)),
    "sweep_mtilde.py": Smoke(("--duration", "0.05", "--ratios", "1.0", "--controllers", "artdic")),
    "tuned_vs_paper.py": Smoke(("--laws", "artdic", "--budget", "2", "--window-s", "0.05", "--workers", "1",
                                "--out-dir", "{tmp}"), why_slow="runs `tune` in a subprocess on 24 plants"),
}


def test_every_script_has_a_smoke_entry() -> None:
    assert sorted(p.name for p in SCRIPTS.glob("*.py")) == sorted(SMOKE)


def _params() -> list[object]:
    return [pytest.param(name, marks=[pytest.mark.slow] if s.why_slow else [], id=name.removesuffix(".py"))
            for name, s in sorted(SMOKE.items())]


@pytest.mark.parametrize("name", _params())
def test_script_runs_with_its_smallest_arguments(name: str, tmp_path: Path) -> None:
    smoke = SMOKE[name]
    if name == "perf_table.py":  # renders saved benchmark output: the shapes test_perf_table pins
        from test_perf_table import _loop, _sim

        (tmp_path / "sim.json").write_text(json.dumps(_sim()))
        (tmp_path / "loop.json").write_text(json.dumps(_loop()))
    args = ["--help"] if smoke.help_only else [a.replace("{tmp}", str(tmp_path)) for a in smoke.args]
    proc = subprocess.run([sys.executable, str(SCRIPTS / name), *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=10 * HANG_S, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    if smoke.help_only:
        assert proc.stdout.startswith("usage:"), proc.stdout[:500]
    elif smoke.prints_json:
        json.loads(proc.stdout)


def test_check_interop_help_is_help_not_a_file_name() -> None:
    proc = subprocess.run([sys.executable, str(SCRIPTS / "check_interop.py"), "--help"], capture_output=True,
                          text=True, timeout=HANG_S, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert proc.returncode == 0 and "usage: check_interop.py" in proc.stdout, proc.stderr[-2000:]


def test_soak_writes_its_docs_table_from_a_saved_json(tmp_path: Path) -> None:
    """scripts/soak.py --from-json J --docs D: the table between D's soak markers comes from J, the rest stays."""
    result = {"command": "scripts/soak.py --minutes 60", "minutes": 60, "controller": "artdic",
              "final_state": "finished", "load_1min": {"start": 0.4, "end": 0.6}, "samples_recorded": 1000,
              "ring_drops": 0, "rss_warmup_s": 720.0,
              "viewers": {"sub-early": {"received": 1000, "missing_vs_recording": 0, "own_lost": [0]},
                          "foxglove-client": {"received": 990, "missing_vs_recording": 10, "own_lost": [10],
                                              "bridge_dropped": [10], "bridge_upstream_lost": 0}},
              "foxglove_bridge": {"sample_messages": 1000, "backlog": 53524, "dropped_samples": 10,
                                  "drop_episodes": [{"client": 1, "dropped": 10, "start_s": 1.0, "end_s": 2.0}]},
              "rss_mib": {"service": {"warmup_mib": 180.0, "max_after_mib": 181.5, "growth_mib": 1.5}},
              "verdict": {"no_loss_or_counted": True, "foxglove_drops_counted_by_bridge": True,
                          "rss_growth_below_5_mib": True}}
    saved = tmp_path / "soak.json"
    saved.write_text(json.dumps(result))
    doc = tmp_path / "reliability.md"
    doc.write_text("before\n<!-- soak:begin -->\nold table\n<!-- soak:end -->\nafter\n")
    res = subprocess.run([sys.executable, str(SCRIPTS / "soak.py"), "--from-json", str(saved), "--docs", str(doc)],
                         capture_output=True, text=True, timeout=HANG_S)
    assert res.returncode == 0, res.stderr
    text = doc.read_text()
    assert text.startswith("before\n<!-- soak:begin -->") and text.endswith("<!-- soak:end -->\nafter\n")
    assert "old table" not in text and "`scripts/soak.py --minutes 60`" in text
    assert "| foxglove-client | 990 | 10 | 10 | dropped 10; never received 0 |" in text
    assert "| service | 180.0 | 181.5 | 1.5 |" in text and "in 1 episode(s)" in text

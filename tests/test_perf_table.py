"""scripts/perf_table.py renders the README's performance table from the benches' JSON (no timing here)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "perf_table.py"


def _module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("perf_table", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


pt = _module()


def _sim(compiled: bool = True, kernels: list[str] | None = None) -> dict[str, Any]:
    jit = {"compiled": compiled, "numba": "0.68.1" if compiled else None,
           "reason": None if compiled else "PUNCTURE_RT_JIT=0"}
    return {
        "command": "scripts/bench_sim.py --repeat 3 --throughput", "nproc": 2, "jit": jit,
        "loadavg_1min_start": 1.5, "loadavg_1min_end": 3.25,
        "lockstep": {"compiled": {"compiled_kernels": ["a.k"] if kernels is None else kernels,
                                  "parts_us": {"rig_read_write_us": 0.4, "controller_step_us": 0.3}},
                     "interpreted": {"parts_us": {"rig_read_write_us": 8.4, "controller_step_us": 2.1}}},
        "startup": {"cold_s": 7.5, "warm_s": 0.42, "interpreted_import_plus_first_call_s": 0.61},
        "targets": [
            {"key": "lockstep_recording", "what": "lockstep with MCAP", "unit": "× real time", "cmp": ">=",
             "target": 200.0, "interpreted": 5.3, "compiled": 250.0, "met": True},
            {"key": "lockstep_no_recording", "what": "lockstep, no recording", "unit": "× real time", "cmp": ">=",
             "target": 1000.0, "interpreted": 6.1, "compiled": 812.5, "met": False},
            {"key": "jit_startup_warm", "what": "JIT warm", "unit": "s", "cmp": "<=", "target": 0.5,
             "interpreted": None, "compiled": 0.42, "met": True},
            {"key": "throughput", "what": "sweep | throughput", "unit": "sim s / wall s", "cmp": ">=",
             "target": 2000.0, "interpreted": 10.0, "compiled": None, "met": None},
        ],
    }


def _loop() -> dict[str, Any]:
    return {
        "command": "scripts/bench_loop.py --duration 3", "nproc": 2, "loadavg_1min": 2.0,
        "jit": {"compiled": True, "numba": "0.68.1", "reason": None},
        "runs": [{"rate_hz": 10000.0, "c_busywait": {"missed_fraction": 0.05},
                  "cyclictest": {"p99_us": 40.0},
                  "loop": {"compiled": {"missed_fraction": 0.06, "lateness_us": {"p99": 12.0}},
                           "interpreted": {"missed_fraction": 0.08, "lateness_us": {"p99": 45.0}}}}],
        "targets": [
            {"key": "tick_compute_median", "what": "tick median", "unit": "µs", "cmp": "<=", "target": 5.0,
             "interpreted": 26.75, "compiled": 3.25, "met": True},
            {"key": "missed_ratio_10000", "what": "missed ratio 10 kHz", "unit": "× C loop", "cmp": "<=",
             "target": 2.0, "interpreted": 1.6, "compiled": 1.2, "met": True},
        ],
    }


def _table_rows(block: str) -> list[list[str]]:
    out = []
    for line in block.splitlines():
        if line.startswith("| ") and not line.startswith("| what ") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
            out.append(cells)
    return out


def test_one_row_per_target_with_before_after_target_met_and_command() -> None:
    block = pt.render(_sim(), _loop())
    rows = _table_rows(block)
    by_what = {r[0]: r for r in rows}
    assert by_what["lockstep with MCAP"][1:5] == ["5.30 × real time", "250 × real time", "≥ 200 × real time", "met"]
    assert by_what["lockstep, no recording"][4] == "**not met**"  # a missed target says so
    assert by_what["JIT warm"][1:5] == ["—", "0.42 s", "≤ 0.5 s", "met"]
    assert by_what["sweep \\| throughput"][2:5] == ["—", "≥ 2000 sim s / wall s", "not measured"]  # pipe escaped
    assert by_what["tick median"][1:5] == ["26.8 µs", "3.25 µs", "≤ 5.00 µs", "met"]
    assert by_what["lockstep with MCAP"][5] == "`.venv/bin/python scripts/bench_sim.py --repeat 3 --throughput`"
    assert by_what["tick median"][5] == "`.venv/bin/python scripts/bench_loop.py --duration 3`"
    assert all(len(r) == 7 for r in rows)
    assert by_what["lockstep with MCAP"][6] == "1.5–3.2" and by_what["tick median"][6] == "2.0"  # each bench's load
    targets = [r for r in rows if r[3].startswith(("≥", "≤"))]
    assert len(targets) == 6  # 4 from bench_sim + 2 from bench_loop
    assert "2 cores, 1-min load average 1.5–3.2" in block and "compiled with numba 0.68.1" in block


def test_context_rows_carry_no_verdict() -> None:
    rows = _table_rows(pt.render(_sim(), _loop()))
    ctx = [r for r in rows if not r[3].startswith(("≥", "≤"))]
    assert ctx and all(r[4] == "—" for r in ctx)
    missed = next(r for r in ctx if "periods missed" in r[0])
    assert "C anchor, same strategy: 5.00 %" in missed[0] and missed[1:3] == ["8.00 %", "6.00 %"]


def test_compiled_path_off_is_not_judged() -> None:
    block = pt.render(_sim(compiled=False), {**_loop(), "jit": {"compiled": False, "reason": "PUNCTURE_RT_JIT=0"}})
    rows = _table_rows(block)
    assert all(r[2] == "compiled path off" and r[4] == "not measured" for r in rows if r[3].startswith(("≥", "≤")))
    assert "the compiled path was off" in block


def test_no_kernel_ran_compiled_is_said() -> None:
    assert "no kernel ran compiled" in pt.render(_sim(kernels=[]), _loop())


def test_splice_replaces_only_between_markers() -> None:
    readme = f"# T\n\nbefore\n{pt.BEGIN}\nold | row\n{pt.END}\nafter\n"
    out = pt.splice(readme, "NEW")
    assert out == f"# T\n\nbefore\n{pt.BEGIN}\nNEW\n{pt.END}\nafter\n"
    assert pt.splice(out, "NEW") == out  # idempotent
    with pytest.raises(pt.TableError, match="markers"):
        pt.splice("# no markers\n", "NEW")


def test_cli_renders_saved_json_into_a_readme(tmp_path: Path) -> None:
    (tmp_path / "s.json").write_text(json.dumps(_sim()))
    (tmp_path / "l.json").write_text(json.dumps(_loop()))
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{pt.BEGIN}\nstale\n{pt.END}\nrest\n")
    args = [sys.executable, str(SCRIPT), "--sim-json", str(tmp_path / "s.json"), "--loop-json",
            str(tmp_path / "l.json"), "--readme", str(readme)]
    proc = subprocess.run(args, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    text = readme.read_text()
    assert "stale" not in text and "| lockstep with MCAP |" in text and text.endswith(f"{pt.END}\nrest\n")
    proc = subprocess.run([*args, "--no-write", "--json"], capture_output=True, text=True)
    assert proc.returncode == 0 and len(json.loads(proc.stdout)["rows"]) >= 6


def test_cli_bad_input_is_one_line_and_exit_2(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    (tmp_path / "bad.json").write_text("{not json")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--readme", str(readme), "--sim-json",
                           str(tmp_path / "bad.json"), "--loop-json", str(tmp_path / "bad.json")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "markers" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert readme.read_text() == "no markers here\n"  # the input is never overwritten
    readme.write_text(f"{pt.BEGIN}\n{pt.END}\n")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--readme", str(readme), "--sim-json",
                           str(tmp_path / "bad.json"), "--loop-json", str(tmp_path / "bad.json")],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "bad.json" in proc.stderr and "Traceback" not in proc.stderr


def test_a_failed_part_is_named_under_the_table_and_gets_no_figure() -> None:
    sim = _sim()
    sim["targets"][1]["compiled"] = None
    sim["targets"][1]["met"] = None
    sim["failed"] = ["lockstep, compiled path: AttributeError: boom"]
    block = pt.render(sim, _loop())
    assert "**No figure, the benchmark failed:** lockstep, compiled path: AttributeError: boom." in block
    row = next(r for r in _table_rows(block) if r[0] == "lockstep, no recording")
    assert row[2] == "—" and row[4] == "not measured"


def test_floor_rows_give_each_piece_against_the_budget() -> None:
    sim = _sim()
    sim["floor"] = {"ok": True, "plant_substeps_per_tick": 4, "budget_ns_for_1000x": 100.0,
                    "ns_per_tick_median": {"plant": 97.0, "controller": 103.0, "references": 42.0, "tick": 390.0}}
    rows = {r[0]: r for r in _table_rows(pt.render(sim, _loop()))}
    plant = rows["per tick, compiled, alone: the simulated rig's mechanics (4 substeps)"]
    assert plant[2:5] == ["97.0 ns", "— (1000× real time leaves 100 ns a tick)", "—"]
    assert rows["per tick, compiled, alone: the whole lockstep tick (no recording)"][2] == "390 ns"
    assert not any(r[0].startswith("per tick, compiled") for r in _table_rows(pt.render(_sim(), _loop())))


def test_other_groups_render_from_the_store_or_say_not_measured() -> None:
    store = {"first_result": {"data": {"median_s": 38.2, "target_s": 45.0, "met": True}, "load_1min": [0.4, 0.9],
                              "measured_at": "2026-12-20"},
             "reproduce": {"data": {"process_wall_s": 312.0, "runs": 400, "cpu_s": 590.0}, "load_1min": [1.2, 1.3],
                           "measured_at": "2026-12-21"},
             "tune": {"data": {"supported": False}, "load_1min": [1.0, 1.0], "measured_at": "2026-12-21"}}
    block = pt.render(_sim(), _loop(), store=store)
    rows = {r[0].split(" (")[0]: r for r in _table_rows(block)}
    first = rows["first result from `git clone`"]
    assert first[2:5] == ["38.2 s", "≤ 45.0 s", "met"] and first[6] == "0.4–0.9"
    rep = next(r for k, r in rows.items() if k.startswith("`reproduce` wall time"))
    assert rep[2:5] == ["312 s", "≤ 300 s", "**not met**"] and "400 runs" in rep[0] and rep[6] == "1.2–1.3"
    assert "has no robust tune" in rows["robust tune wall time"][2]
    timed = {"tune": {"data": {"supported": True, "ok": True, "wall_s": 700.0}, "load_1min": [1.0, 1.0],
                      "measured_at": "2026-12-21"}}
    tune = {r[0].split(" (")[0]: r for r in _table_rows(pt.render(_sim(), _loop(), store=timed))}["robust tune wall time"]
    assert tune[2:5] == ["700 s", "≤ 600 s", "**not met**"]
    assert "groups measured 2026-12-20, 2026-12-21" in block
    empty = {r[0].split(" (")[0]: r for r in _table_rows(pt.render(_sim(), _loop(), store={}))}
    assert empty["first result from `git clone`"][2] == "not measured"
    assert empty["first result from `git clone`"][4] == "not measured" and empty["robust tune wall time"][6] == "not recorded"


def test_rows_measures_only_the_named_groups_and_keeps_the_others(tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    store = tmp_path / "perf.json"
    store.write_text(json.dumps({"sim": {"data": _sim(), "load_1min": [1.0, 1.1], "measured_at": "old"},
                                 "loop": {"data": _loop(), "load_1min": [1.0, 1.1], "measured_at": "old"}}))
    readme = tmp_path / "README.md"
    readme.write_text(f"{pt.BEGIN}\n{pt.END}\n")
    asked: list[str] = []

    def fake(group: str) -> dict[str, Any]:
        asked.append(group)
        return {"data": {"median_s": 30.0, "target_s": 45.0, "met": True}, "load_1min": [0.5, 0.6],
                "measured_at": "new"}

    monkeypatch.setattr(pt, "measure", fake)
    assert pt.main(["--rows", "first_result", "--store", str(store), "--readme", str(readme)]) == 0
    assert asked == ["first_result"]
    kept = json.loads(store.read_text())
    assert kept["sim"]["measured_at"] == "old" and kept["first_result"]["measured_at"] == "new"
    text = readme.read_text()
    assert "| lockstep with MCAP |" in text and "30.0 s" in text
    assert pt.main(["--rows", "nonsense", "--store", str(store), "--readme", str(readme)]) == 2


def test_a_bench_never_measured_gets_a_not_measured_row() -> None:
    rows = _table_rows(pt.render({}, _loop(), store={}))
    sim = next(r for r in rows if r[0] == "the rows of scripts/bench_sim.py")
    assert sim[2] == "not measured" and sim[4] == "not measured" and "--rows sim" in sim[5]

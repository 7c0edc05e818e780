"""replay info / export / plot on synthetic recordings."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from puncture_rt.core.sample import FIELD_NAMES, SAMPLE_DTYPE
from puncture_rt.recording.writer import McapRecorder
from puncture_rt.core.lifecycle import state_name
from puncture_rt.replay.export import column_header, export_csv
from puncture_rt.replay.info import info, seq_gaps

PHASES = ["approach", "track"]
CONFIG = {
    "run_source": "<embedded>",
    "rig_source": "<embedded>",
    "run": {"controller": "aretdic", "scenario": {"name": "cosine"}},
    "rig": {"name": "sim", "backend": "sim"},
}


def make(n: int) -> np.ndarray:
    r = np.zeros(n, dtype=SAMPLE_DTYPE)
    r["seq"] = np.arange(n)
    r["t_ns"] = np.arange(n) * 100_000
    r["t_s"] = r["t_ns"] * 1e-9
    t = r["t_s"]
    r["f_ref_un"] = 250 - 250 * np.cos(np.pi * t)
    r["f_un"] = r["f_ref_un"] + np.sin(50 * t)
    r["x_ref_um"] = 50 - 50 * np.cos(np.pi * t)
    r["x_um"] = r["x_ref_um"] + 0.1 * np.cos(30 * t)
    r["phase"] = (np.arange(n) >= n // 2).astype(np.uint8)
    return r


def record(path: Path, samples: np.ndarray) -> Path:
    rec = McapRecorder(path, t0_ns=1_765_000_000_000_000_000, chunk_size=64 * 1024)
    rec.write_run_metadata(CONFIG, PHASES, {})
    rec.write_event(0, 0, "transition", {"to": "running"})
    rec.write_samples(samples, PHASES)
    rec.close({"ok": True})
    return path


def test_info_reports_injected_gap(tmp_path: Path) -> None:
    s = make(10_000)
    keep = np.ones(len(s), bool)
    keep[4000:4025] = False  # 25 missing after seq 3999
    keep[7000] = False  # 1 missing after seq 6999
    p = record(tmp_path / "gap.mcap", s[keep])
    out = info(p)
    assert out["gaps"] == [[3999, 25], [6999, 1]]
    assert out["missing_total"] == 26
    assert out["samples"] == 10_000 - 26
    assert out["rate_hz"] == pytest.approx(10_000.0)
    assert out["duration_s"] == pytest.approx(9999 * 1e-4)
    assert out["config"]["controller"] == "aretdic"
    assert out["config"]["scenario"] == "cosine"
    assert out["config"]["rig_name"] == "sim" and out["config"]["backend"] == "sim"
    assert out["events"][0]["kind"] == "transition"
    assert out["truncated"] is False and out["warning"] is None
    assert set(out["phases"]) == set(PHASES)
    json.dumps(out)


def test_seq_gaps_none() -> None:
    assert seq_gaps(np.arange(10, dtype=np.uint64)) == []


def test_export_csv(tmp_path: Path) -> None:
    s = make(3000)
    s["state"][:100], s["state"][100:2900], s["state"][2900:] = 1, 2, 4  # armed, running, finished
    p = record(tmp_path / "e.mcap", s)
    out_csv = tmp_path / "e.csv"
    res = export_csv(p, out_csv)
    assert res["rows"] == 3000
    with open(out_csv, newline="") as f:
        rows = list(csv.reader(f))
    names = [n for n in FIELD_NAMES if n != "pad"]  # the layout padding is not the user's business
    assert rows[0] == [column_header(n) for n in names] + ["phase_name"]
    assert rows[0][:4] == ["seq", "t_ns [ns]", "lateness_ns [ns]", "t_s [s]"]
    assert {"f_un [µN]", "x_um [µm]", "u_v [V]", "k_hat [µm/s²]", "state"} <= set(rows[0]) and "pad" not in rows[0]
    assert len(rows) == 3001
    assert rows[1][-1] == "approach" and rows[-1][-1] == "track"
    assert float(rows[1234][names.index("f_un")]) == s["f_un"][1233]
    states = {r[names.index("state")] for r in rows[1:]}
    assert states == {"armed", "running", "finished"} == {state_name(int(v)) for v in np.unique(s["state"])}
    json.dumps(res)


def test_plot_writes_png(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from puncture_rt.replay.plot import plot

    p = record(tmp_path / "pl.mcap", make(5000))
    png = tmp_path / "pl.png"
    res = plot(p, png)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert res["samples"] == 5000


def test_plot_without_matplotlib(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from puncture_rt.core.errors import PunctureError
    from puncture_rt.replay import plot as plot_mod

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(PunctureError, match=r"pip install 'puncture-rt\[plot\]'"):
        plot_mod.plot(tmp_path / "x.mcap", tmp_path / "x.png")


def test_export_csv_uses_lf_line_endings(tmp_path: Path) -> None:
    p = record(tmp_path / "lf.mcap", make(50))
    out_csv = tmp_path / "lf.csv"
    export_csv(p, out_csv)
    data = out_csv.read_bytes()
    assert b"\r" not in data and data.count(b"\n") == 51


def test_plot_has_a_u_panel(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from puncture_rt.replay import plot as plot_mod

    seen: list[list[str]] = []
    real_close = plt.close

    def spy(fig: object) -> None:
        seen.append([ax.get_ylabel() for ax in fig.axes])  # type: ignore[attr-defined]
        real_close(fig)

    monkeypatch.setattr(plt, "close", spy)
    plot_mod.plot(record(tmp_path / "u.mcap", make(500)), tmp_path / "u.png")
    assert seen and seen[0][-1] == "$u$ (V)" and len(seen[0]) == 5


def test_metrics_name_the_run(tmp_path: Path) -> None:
    from puncture_rt.replay.metrics import metrics

    s = make(2000)
    s["state"] = 2
    res = metrics(record(tmp_path / "m.mcap", s))
    assert (res["controller"], res["scenario"], res["rig"]) == ("aretdic", "cosine", "sim")
    assert res["final_state"] == "running"  # no final_state in this summary: the last sample's state


def test_replay_commands_read_a_version_1_file(tmp_path: Path) -> None:
    """A recording made before the ROS 2 rename (f_uN, u_V, H_hat, Xi; JSON events) still replays."""
    from _legacy import write_v1
    from typer.testing import CliRunner

    from puncture_rt.cli.main import app
    from puncture_rt.replay.metrics import metrics

    s = make(3000)
    s["state"] = 2
    ev = {"t_ns": 0, "seq": 0, "kind": "transition", "detail": {"from": "armed", "to": "running"}}
    p = write_v1(tmp_path / "old.mcap", s, PHASES, [ev], CONFIG)
    out = info(p)
    assert out["schema_version"] == 1 and out["samples"] == 3000 and out["events"] == [ev]
    m = metrics(p)
    new = metrics(record(tmp_path / "new.mcap", s))
    assert m["overall"] == new["overall"] and m["controller"] == "aretdic"
    res = CliRunner().invoke(app, ["replay", "export", str(p), "--csv", str(tmp_path / "old.csv")])
    assert res.exit_code == 0, res.output
    with open(tmp_path / "old.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][:6] == ["seq", "t_ns [ns]", "lateness_ns [ns]", "t_s [s]", "x_um [µm]", "f_un [µN]"]
    assert float(rows[100][rows[0].index("f_un [µN]")]) == s["f_un"][99]
    res = CliRunner().invoke(app, ["replay", "metrics", str(p)])
    assert res.exit_code == 0 and "controller aretdic  scenario cosine  rig sim" in res.output, res.output


def test_info_text_rounds_its_figures_and_names_their_units(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from puncture_rt.cli.main import app

    s = make(20_040)  # 2.0039 s: (ns * 1e-9) would print 2.0039000000000002
    p = record(tmp_path / "r.mcap", s)
    res = CliRunner().invoke(app, ["replay", "info", str(p)])
    assert res.exit_code == 0, res.output
    lines = {ln.split()[0]: ln.split(None, 1)[1].strip() for ln in res.output.splitlines() if len(ln.split()) > 1}
    assert lines["duration_s"] == "2.0039 s" and lines["rate_hz"] == "10000 Hz"
    assert info(p)["duration_s"] == 2.0039  # the JSON: the exact decimal of the ns count


def test_plot_marks_events_and_scales_errors_to_the_running_samples(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """Phase starts, the chorion's give-way and a fault are marked; the error panels span the
    running samples' error (±1 µN here), not the 600 µN of the stop ramp; the armed wait is its own span."""
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from puncture_rt.replay import plot as plot_mod

    s = make(5000)
    s["state"][:500], s["state"][500:4000], s["state"][4000:] = 1, 2, 5  # armed, running, fault
    s["f_un"][4000:] = s["f_ref_un"][4000:] + 600.0  # the stop ramp after the fault: a huge "error"
    p = tmp_path / "ev.mcap"
    rec = McapRecorder(p, t0_ns=0, chunk_size=64 * 1024)
    rec.write_run_metadata(CONFIG, PHASES, {})
    rec.write_event(int(s["t_ns"][500]), 500, "phase", {"index": 0, "name": PHASES[0]})
    rec.write_event(int(s["t_ns"][2500]), 2500, "phase_end", {"index": 0, "name": PHASES[0], "reason": "force_drop"})
    rec.write_event(int(s["t_ns"][2500]), 2500, "phase", {"index": 1, "name": PHASES[1]})
    rec.write_event(int(s["t_ns"][4000]), 4000, "fault", {"check": "force_limit"})
    rec.write_samples(s, PHASES)
    rec.close({"ok": True})
    seen: list[tuple[tuple[float, float], list[str]]] = []
    real_close = plt.close

    def spy(fig: object) -> None:
        ax_ef = fig.axes[1]  # type: ignore[attr-defined]
        seen.append((ax_ef.get_ylim(), [tx.get_text() for ax in fig.axes for tx in ax.texts]))  # type: ignore[attr-defined]
        real_close(fig)

    monkeypatch.setattr(plt, "close", spy)
    res = plot_mod.plot(p)  # no out: beside the recording
    assert res["out"] == str(tmp_path / "ev.png") and (tmp_path / "ev.png").is_file()
    assert res["marks"] == {"phase_starts": 1, "give_ways": 1, "faults": 1}
    (lo, hi), texts = seen[0]
    assert -5.0 < lo < -0.5 and 0.5 < hi < 5.0, (lo, hi)  # e_f = sin(50 t) while running
    assert {"armed", "chorion gives way", "fault: force_limit"} <= set(texts), texts


def test_compare_puts_two_recordings_side_by_side(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from puncture_rt.cli.main import app
    from puncture_rt.replay.compare import compare
    from puncture_rt.replay.metrics import metrics

    s = make(4000)
    s["state"] = 2
    worse = s.copy()
    worse["f_un"] = worse["f_ref_un"] + 3 * np.sin(50 * worse["t_s"])  # three times the force error
    a, b = record(tmp_path / "a.mcap", s), record(tmp_path / "b.mcap", worse)
    res = compare(a, b)
    assert res.a["overall"] == metrics(a)["overall"] and res.b["overall"] == metrics(b)["overall"]
    d = res.delta()["overall"]
    ra, rb = res.a["overall"]["force"]["rmse_uN"], res.b["overall"]["force"]["rmse_uN"]
    assert d["force_rmse_uN"] == pytest.approx(rb - ra) and rb == pytest.approx(3 * ra)
    assert d["position_rmse_um"] == 0.0
    run = CliRunner().invoke(app, ["replay", "compare", str(a), str(b), "--json"])
    assert run.exit_code == 0, run.output
    got = json.loads(run.output)
    assert set(got) == {"a", "b", "delta_b_minus_a", "plot"} and got["a"]["path"] == str(a)
    text = CliRunner().invoke(app, ["replay", "compare", str(a), str(b)])
    assert text.exit_code == 0 and "A: aretdic" in text.output and "units: force µN" in text.output


def test_compare_plot_is_one_png_and_never_an_input(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from typer.testing import CliRunner

    from puncture_rt.cli.main import app

    a, b = record(tmp_path / "a.mcap", make(2000)), record(tmp_path / "b.mcap", make(2000))
    png = tmp_path / "ab.png"
    r = CliRunner().invoke(app, ["replay", "compare", str(a), str(b), "--plot", str(png)])
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = b.read_bytes()
    r = CliRunner().invoke(app, ["replay", "compare", str(a), str(b), "--plot", str(b), "--force"])
    assert r.exit_code == 2 and b.read_bytes() == before

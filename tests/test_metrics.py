"""Tracking metrics against values computed by hand."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from puncture_rt.analysis.metrics import running_samples, summarize
from puncture_rt.core.lifecycle import State
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.recording.writer import McapRecorder
from puncture_rt.replay.metrics import metrics


def tiny() -> np.ndarray:
    """4 samples, 2 phases, known errors: e_f = [3, -4, 1, 2] µN, e_p = [0.5, -0.5, 2, 0] µm."""
    r = np.zeros(4, dtype=SAMPLE_DTYPE)
    r["seq"] = [0, 1, 2, 3]
    r["t_ns"] = [0, 100_000, 200_000, 300_000]
    r["t_s"] = r["t_ns"] * 1e-9
    r["f_ref_un"] = [100.0, 100.0, 200.0, 200.0]
    r["f_un"] = [103.0, 96.0, 201.0, 202.0]
    r["x_ref_um"] = [10.0, 10.0, 20.0, 20.0]
    r["x_um"] = [10.5, 9.5, 22.0, 20.0]
    r["phase"] = [0, 0, 1, 1]
    r["state"] = int(State.RUNNING)
    return r


def test_hand_computed() -> None:
    m = summarize(tiny(), ["approach", "track"])
    o = m["overall"]
    assert o["samples"] == 4
    assert math.isclose(o["duration_s"], 300e-6)
    assert math.isclose(o["force"]["rmse_uN"], math.sqrt((9 + 16 + 1 + 4) / 4))
    assert o["force"]["max_uN"] == 4.0
    assert math.isclose(o["force"]["rmse_mN"], math.sqrt(30 / 4) * 1e-3)
    assert math.isclose(o["force"]["max_mN"], 4e-3)
    assert math.isclose(o["position"]["rmse_um"], math.sqrt((0.25 + 0.25 + 4 + 0) / 4))
    assert o["position"]["max_um"] == 2.0
    a, t = m["phases"]["approach"], m["phases"]["track"]
    assert a["samples"] == 2 and t["samples"] == 2
    assert math.isclose(a["force"]["rmse_uN"], math.sqrt((9 + 16) / 2))
    assert a["force"]["max_uN"] == 4.0
    assert math.isclose(t["force"]["rmse_uN"], math.sqrt((1 + 4) / 2))
    assert t["force"]["max_uN"] == 2.0
    assert math.isclose(a["position"]["rmse_um"], 0.5)
    assert math.isclose(t["position"]["rmse_um"], math.sqrt(4 / 2))
    json.dumps(m)  # JSON-ready


def test_window_and_nan() -> None:
    r = tiny()
    r["f_un"][1] = np.nan
    m = summarize(r, ["approach", "track"], position_window={"late": (150e-6, 1.0)})
    assert m["overall"]["force"]["non_finite"] == 1
    assert math.isclose(m["overall"]["force"]["rmse_uN"], math.sqrt((9 + 1 + 4) / 3))
    w = m["windows"]["late"]
    assert w["samples"] == 2 and w["position"]["max_um"] == 2.0


def test_empty() -> None:
    m = summarize(np.zeros(0, dtype=SAMPLE_DTYPE), [])
    assert m["overall"]["samples"] == 0 and m["overall"]["force"]["rmse_uN"] is None
    json.dumps(m)


def test_replay_metrics_equals_summarize(tmp_path: Path) -> None:
    r = tiny()
    p = tmp_path / "tiny.mcap"
    rec = McapRecorder(p, t0_ns=0)
    rec.write_run_metadata({}, ["approach", "track"], {})
    rec.write_samples(r, ["approach", "track"])
    rec.close(summarize(r, ["approach", "track"]))
    m = metrics(p)
    direct = summarize(r, ["approach", "track"])
    assert {k: m[k] for k in direct} == direct
    assert m["truncated"] is False


def test_replay_metrics_cover_running_samples_only(tmp_path: Path) -> None:
    """Armed and stop-ramp samples are recorded but, as in `simulate`, not scored."""
    r = np.concatenate([tiny(), tiny()[:1]])
    r["seq"][-1] = 4
    r["f_un"][-1] = 1e6             # a huge error while stopping
    r["state"][-1] = int(State.STOPPING)
    p = tmp_path / "stop.mcap"
    rec = McapRecorder(p, t0_ns=0)
    rec.write_run_metadata({}, ["approach", "track"], {})
    rec.write_samples(r, ["approach", "track"])
    rec.close(None)
    m = metrics(p)
    assert m["overall"]["samples"] == 4
    assert m["overall"] == summarize(running_samples(r), ["approach", "track"])["overall"]


def test_streaming_accumulator_equals_summarize() -> None:
    """The I/O process's constant-memory metrics equal summarize() on the same samples."""
    from puncture_rt.analysis.metrics import MetricsAccumulator

    rng = np.random.default_rng(3)
    n = 50_000
    r = np.zeros(n, dtype=SAMPLE_DTYPE)
    r["seq"] = np.arange(n)
    r["t_s"] = np.arange(n) * 1e-4
    r["f_un"] = rng.normal(200.0, 15.0, n)
    r["f_ref_un"] = 200.0
    r["x_um"] = rng.normal(50.0, 2.0, n)
    r["x_ref_um"] = 50.0
    r["phase"] = (np.arange(n) >= 30_000).astype(np.uint8) + (np.arange(n) >= 45_000)
    r["state"] = int(State.RUNNING)
    r["state"][:100] = int(State.ARMED)          # not scored
    r["state"][-50:] = int(State.STOPPING)       # not scored
    r["f_un"][777] = np.nan                      # counted as non-finite
    acc = MetricsAccumulator()
    for i in range(0, n, 4096):                  # as the ring is drained
        acc.add(r[i:i + 4096])
    got = acc.result(["a", "b", "c"])
    want = summarize(running_samples(r), ["a", "b", "c"])

    def close(a: object, b: object) -> None:
        if isinstance(a, dict):
            assert isinstance(b, dict) and a.keys() == b.keys()
            for k in a:
                close(a[k], b[k])
        elif isinstance(a, float):
            assert math.isclose(a, b, rel_tol=1e-12), (a, b)  # type: ignore[arg-type]
        else:
            assert a == b

    close(got, want)


# --- windowed metrics (the session study, issue 19) --------------------------------------------

def _session_samples(n: int, dt: float = 1e-4) -> np.ndarray:
    s = np.zeros(n, dtype=SAMPLE_DTYPE)
    t = np.arange(n) * dt
    s["t_s"] = t
    s["state"] = int(State.RUNNING)
    s["f_ref_un"] = 100.0
    s["f_un"] = 100.0 + np.where(t < n * dt / 2, 1.0, 3.0)   # error 1 µN, then 3 µN
    s["u_v"] = 10.0 + 2.0 * math.sqrt(2.0) * np.sin(2.0 * np.pi * 2500.0 * t)  # 2 V rms at 2.5 kHz, above 500 Hz
    s["k_hat"] = np.arange(n, dtype=float)
    s["flags"] = np.where(np.arange(n) % 4 == 0, 1 << 4, 0)   # a quarter of the ticks limited
    return s


def test_windowed_metrics_by_hand_and_independent_of_blocks() -> None:
    from puncture_rt.analysis.metrics import WindowedMetrics, span

    s = _session_samples(40_000)
    a, b = WindowedMetrics(1.0, 1e-4), WindowedMetrics(1.0, 1e-4)
    a.add(s)
    for k in range(0, len(s), 777):  # odd blocks across the window edges
        b.add(s[k:k + 777])
    wa, wb = a.finish(), b.finish()
    assert wa == wb and len(wa) == 4
    assert [round(w.force_rmse_uN, 12) for w in wa] == [1.0, 1.0, 3.0, 3.0]
    assert all(w.chatter_V == pytest.approx(2.0, rel=1e-9) for w in wa)
    assert all(w.limited_share == 0.25 for w in wa)
    assert wa[-1].k_hat_end_um_s2 == 39_999.0
    whole = span(wa, 0.0, 4.0)
    assert whole is not None and whole.force_rmse_uN == pytest.approx(math.sqrt(5.0)) and whole.force_max_uN == 3.0
    assert span(wa, 10.0, 20.0) is None


def test_windowed_metrics_skip_samples_not_running() -> None:
    from puncture_rt.analysis.metrics import WindowedMetrics

    s = _session_samples(20_000)
    s["state"][:10_000] = int(State.ARMED)
    w = WindowedMetrics(1.0, 1e-4)
    w.add(s)
    out = w.finish()
    assert len(out) == 1 and out[0].t0_s == pytest.approx(1.0) and out[0].force_rmse_uN == pytest.approx(3.0)

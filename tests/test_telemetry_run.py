"""A real 2 s `run` seen from a remote Zenoh subscriber on loopback: samples, status, events, info."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from _hang import HANG_S
from _net import free_port
from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.core.lifecycle import State
from puncture_rt.service.realtime import run
from puncture_rt.recording.reader import read_recording
from puncture_rt.telemetry.session import loopback_overrides, open_session
from puncture_rt.telemetry.subscriber import TelemetrySubscriber, query_info

REPO = Path(__file__).resolve().parents[1]
# timing limits opened: this test is about telemetry, and the shared VM stalls
OPEN = ["telemetry.enabled=true", *SUPERVISOR_OFF_OVERRIDES]



def test_subscriber_sees_every_running_seq_status_events_and_info(tmp_path: Path, tolerant_rig: Path) -> None:
    port = free_port()
    remote = open_session(overrides=loopback_overrides(listen=[port]))
    info: dict[str, Any] = {}

    def ask_info() -> None:
        deadline = time.monotonic() + HANG_S
        while time.monotonic() < deadline and not info:
            got = query_info(remote, "sim", timeout=1.0)
            if got:
                info.update(got)
            time.sleep(0.2)

    cfg = resolve(REPO / "configs" / "paper-cosine.toml", rig_path=tolerant_rig, overrides=OPEN)
    out = tmp_path / "live.mcap"
    try:
        with TelemetrySubscriber(remote, "sim", collect=True, keep_events=500) as sub:
            asker = threading.Thread(target=ask_info, daemon=True)
            asker.start()
            # arm for 1 s so the routes exist before the scenario starts
            summary = run(cfg, controller=ControllerName.ARTDIC, duration_s=2.0, out_path=out, rt=False,
                          zenoh_overrides=loopback_overrides(connect=[port], timeout_ms=5000), arm_s=1.0,
                          install_signals=False)
            rec = read_recording(out)
            assert sub.wait_for(lambda s: s.samples_received >= len(rec.samples) - 50, timeout=HANG_S)
            time.sleep(0.5)
            got = sub.records()
            snap = sub.snapshot()
            status = sub.status
            events = sub.events()
            asker.join(timeout=HANG_S)
    finally:
        remote.close()
    assert summary["telemetry"]["ok"] is True, summary["telemetry"]
    running = rec.samples[rec.samples["state"] == int(State.RUNNING)]["seq"]
    seen = set(got["seq"].tolist())
    t = summary["timing"]
    assert len(running) == t["running_ticks"] and len(running) + t["running_missed_periods"] == 20_000
    assert set(running.tolist()) <= seen                                   # every running seq arrived
    assert np.array_equal(np.unique(got["seq"]), np.arange(got["seq"].min(), got["seq"].max() + 1))  # no gaps
    assert snap["gaps"] == 0
    assert status is not None and status.get("state") in {s.name.lower() for s in State}, status
    kinds = {e.get("kind") for e in events}
    assert "transition" in kinds
    assert info, "the info queryable did not answer"
    assert info["source"] == "run" and info["software"]["version"] and info["start_wall_s"] > 0
    assert info["config"]["run"]["controller"] == "artdic" and info["config"]["rig"]["name"] == "sim"


def _viewer(port: int) -> Any:
    """A client session that connects to the rig's port, retrying as every client does (≤ 200 ms)."""
    from puncture_rt.telemetry.session import CONNECT_RETRY_MAX_MS, load_config, open_config

    ov = loopback_overrides()
    ov["connect/endpoints"] = [f"tcp/127.0.0.1:{port}"]
    cfg = load_config(overrides=ov)
    assert json.loads(cfg.get_json("connect/retry"))["period_max_ms"] <= CONNECT_RETRY_MAX_MS
    return open_config(cfg)


def test_viewers_before_and_after_the_start_get_every_sample_from_seq_0_and_every_event(
        tmp_path: Path, tolerant_rig: Path) -> None:
    """One viewer connects before the rig listens, one joins 0.5 s into the run: with the rig's
    history both get seq 0.. last and every recorded event, and count no loss."""
    port = free_port()
    early_session = _viewer(port)  # nothing listens on the port yet: the client keeps retrying
    late_box: dict[str, Any] = {}
    cfg = resolve(REPO / "configs" / "paper-cosine.toml", rig_path=tolerant_rig, overrides=OPEN)
    out = tmp_path / "hist.mcap"
    try:
        with TelemetrySubscriber(early_session, "sim", collect=True, keep_events=500) as early:

            def join_late() -> None:
                # joins once the rig is well into its run (waits on what the early viewer saw; on a
                # loaded host the loop skips periods, so the count of samples is not a time)
                if early.wait_for(lambda s: s.samples_received >= 2_000 or bool((s.status or {}).get("final")),
                                  timeout=120):
                    sess = _viewer(port)
                    late_box["session"] = sess
                    late_box["sub"] = TelemetrySubscriber(sess, "sim", collect=True, keep_events=500)

            joiner = threading.Thread(target=join_late, daemon=True)
            joiner.start()
            summary = run(cfg, controller=ControllerName.ARTDIC, duration_s=2.0, out_path=out, rt=False,
                          zenoh_overrides=loopback_overrides(listen=[port]), arm_s=0.0, install_signals=False)
            joiner.join(timeout=120)
            rec = read_recording(out)
            n = len(rec.samples)
            late = late_box.get("sub")
            assert late is not None, "the late viewer never joined"
            want_events = len(rec.events)
            for sub in (early, late):
                assert sub.wait_for(lambda s: s.samples_received >= n and len(s.events()) >= want_events
                                    and bool((s.status or {}).get("final")), timeout=30), json.dumps([n, want_events, sub.snapshot()])
            results = [(s.records(), s.snapshot(), s.events()) for s in (early, late)]
            late.close()
    finally:
        if "session" in late_box:
            late_box["session"].close()
        early_session.close()
    assert summary["telemetry"]["ok"] is True, summary["telemetry"]
    want_seq = rec.samples["seq"]
    rec_events = [(e["kind"], e["seq"]) for e in rec.events]
    for got, snap, events in results:
        assert np.array_equal(got["seq"], want_seq), (got["seq"][:3], snap)   # seq 0 .. last, in order
        assert got.tobytes() == rec.samples.tobytes()
        assert snap["lost"] == 0 and snap["gaps"] == 0 and snap["missed_start"] == 0 and snap["zenoh_missed"] == 0
        seen = [(e["kind"], e.get("seq")) for e in events if "t_ns" in e]
        assert seen == rec_events, (seen, rec_events)                      # every event, first one included

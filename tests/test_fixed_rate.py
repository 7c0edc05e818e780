"""The fixed-rate clock and real-time runs on the simulated rig.

No latency numbers are asserted (the test machine is shared and noisy): only counts,
contiguity and the overrun policies' bookkeeping.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time

import numpy as np
import pytest
from _fake_time import FakeTime

from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.config.run import OverrunPolicy
from puncture_rt.hal.base import Status
from puncture_rt.run.clocks.fixed_rate import FixedRateClock, TimingStats
from puncture_rt.core.lifecycle import State
from puncture_rt.service.realtime import run, with_rate
from puncture_rt.recording.reader import read_recording

#: Watchdogs and limits opened wide: a shared 2-core machine stalls now and then, and
#: the controllers do not all survive many missed periods. These tests check the
#: clock's bookkeeping; test_supervisor checks the supervisor itself.
QUIET = ["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES]



def _cfg(*extra: str, rig=None):
    return resolve("configs/paper-cosine.toml", rig_path=rig, overrides=[*QUIET, *extra])


def _collect(clock: FixedRateClock, fake: FakeTime, n: int, delay_at: int | None = None,
             delay_ns: int = 2_000_000) -> tuple[list[int], list[int], list[int], list[int]]:
    """Run ``clock`` on ``fake`` until deadline ``n − 1``; the tick at seq ``delay_at`` takes ``delay_ns``."""
    ks: list[int] = []
    seqs: list[int] = []
    missed: list[int] = []
    lates: list[int] = []

    def tick(seq: int, k: int, t_ns: int, late: int, m: int) -> bool:
        seqs.append(seq)
        ks.append(k)
        missed.append(m)
        lates.append(late)
        if delay_at is not None and seq == delay_at:
            fake.advance(delay_ns)
        return k < n - 1

    clock.run(tick)
    return seqs, ks, missed, lates


def test_skip_keeps_phase_and_counts_missed() -> None:
    fake = FakeTime()
    clock = FixedRateClock(100_000, policy=OverrunPolicy.SKIP, busy_wait_ns=50_000, time_source=fake)
    seqs, ks, missed, lates = _collect(clock, fake, 3000, delay_at=500)
    assert seqs == list(range(len(seqs)))
    assert all(b > a for a, b in zip(ks, ks[1:]))
    # every deadline index is either executed or counted as missed
    assert len(ks) + clock.stats.missed == ks[-1] + 1
    assert ks[-1] == 2999
    assert sum(missed) == clock.stats.missed
    assert missed[501] == 19 and clock.stats.missed == 19  # the 2 ms stall skipped 19 whole periods
    assert ks[501] == ks[500] + 20 and 0 <= lates[501] < 100_000  # the tick runs as the latest passed deadline
    assert clock.stats.missed_in(0, ks[-1] + 1) == clock.stats.missed
    assert all(0 <= late <= 2 * fake.read_ns for i, late in enumerate(lates) if i != 501)  # on time but the stall
    assert fake.slept_s > 0  # the wait slept (on the fake clock) before it spun


def test_catch_up_runs_every_deadline() -> None:
    fake = FakeTime()
    clock = FixedRateClock(100_000, policy=OverrunPolicy.CATCH_UP, busy_wait_ns=50_000, max_backlog=10**9,
                           time_source=fake)
    _, ks, missed, lates = _collect(clock, fake, 2000, delay_at=300)
    assert ks == list(range(2000))
    assert clock.stats.missed == 0 and sum(missed) == 0
    assert clock.stats.late_ticks == 19  # the 2 ms backlog: ticks 301..319 run back to back, late ≥ one period
    assert lates[301] >= 1_900_000 and lates[330] <= 2 * fake.read_ns  # caught up again


def test_catch_up_skips_a_backlog_past_max_backlog() -> None:
    fake = FakeTime()
    clock = FixedRateClock(100_000, policy=OverrunPolicy.CATCH_UP, busy_wait_ns=50_000, max_backlog=10,
                           time_source=fake)
    _, ks, missed, _ = _collect(clock, fake, 500, delay_at=100)
    assert missed[101] == 19 and clock.stats.missed == 19 and ks[101] == 120


def test_hardware_paced_uses_pace() -> None:
    calls = [0]
    fake = FakeTime()

    def pace() -> Status:
        calls[0] += 1
        fake.advance(100_000)  # the next sample clock edge
        return Status.OK

    clock = FixedRateClock(100_000, policy=OverrunPolicy.HARDWARE_PACED, pace=pace, time_source=fake)
    clock.run(lambda *a: True, max_ticks=200)
    assert calls[0] == 200 and clock.ticks == 200
    assert fake.slept_s == 0.0  # paced by the DAQ: the software wait never ran


def test_hardware_paced_missed_clocks_become_missed_periods() -> None:
    """Clocks the DAQ reports missed skip deadlines (watchdog input); a failed wait counts one; t is k·period."""
    script = {10: (Status.OK, 3), 20: (Status.ERROR, 0), 30: (Status.OK, 25)}
    state = {"n": 0, "missed": 0}

    def pace() -> Status:
        st, state["missed"] = script.get(state["n"], (Status.OK, 0))
        state["n"] += 1
        return st

    seen: list[tuple[int, int, int]] = []

    def tick(seq: int, k: int, t_ns: int, late: int, missed: int) -> bool:
        seen.append((k, t_ns, missed))
        return True

    clock = FixedRateClock(100_000, policy=OverrunPolicy.HARDWARE_PACED, pace=pace,
                           pace_missed=lambda: state["missed"], time_source=FakeTime())
    clock.run(tick, max_ticks=40)
    missed = {seq: m for seq, (_, _, m) in enumerate(seen) if m}
    assert missed == {10: 3, 20: 1, 30: 25}
    assert clock.stats.missed == 29 and clock.stats.late_ticks == 3 and clock.stats.pace_errors == 1
    assert [k for k, _, _ in seen] == sorted({k for k, _, _ in seen}) and seen[-1][0] == 39 + 29
    assert all(t == k * 100_000 for k, t, _ in seen)  # the DAQ clock's time, not the host's
    assert clock.stats.missed_in(0, 1000) == 29


def test_idle_gets_the_next_deadline_and_its_time_is_counted() -> None:
    fake = FakeTime()
    given: list[int] = []

    def idle(until_ns: int) -> None:
        given.append(until_ns)
        fake.advance(30_000)  # the slack's work

    clock = FixedRateClock(100_000, policy=OverrunPolicy.SKIP, busy_wait_ns=50_000, idle=idle, time_source=fake)
    clock.run(lambda *a: True, max_ticks=50)
    assert given and all((u - clock.t0_ns) % 100_000 == 0 for u in given)
    st = clock.stats
    assert st.idle_calls == len(given) and st.idle_late == 0 and st.idle_ns >= 30_000 * len(given)


def test_hardware_paced_needs_pace() -> None:
    with pytest.raises(ValueError):
        FixedRateClock(100_000, policy=OverrunPolicy.HARDWARE_PACED)


def test_timing_stats_summary_and_window() -> None:
    st = TimingStats(4)
    for v in (10, 20, 30, 40, 50):
        st.lateness[st.n % st.capacity] = v
        st.n += 1
    st.add_skip(10, 5)
    st.add_skip(100, 3)
    s = st.summary()
    assert s["ticks"] == 5 and s["percentile_ticks"] == 4 and s["missed_periods"] == 8
    assert st.missed_in(12, 101) == 3 + 1
    for key in ("lateness_p50_us", "lateness_p99_us", "lateness_p999_us", "lateness_max_us"):
        assert key in s


def test_with_rate_sets_dt(tolerant_rig) -> None:
    cfg = with_rate(_cfg(rig=tolerant_rig), 20_000.0)
    assert cfg.run.gains.dt_s == pytest.approx(5e-5)


@pytest.mark.parametrize("rate", [0.0, -5.0, 50.0, 200_000.0, 3.0e4, float("nan"), float("inf")])
def test_with_rate_refuses_what_a_run_file_would(tolerant_rig, rate: float) -> None:
    # the library takes the same range as gains.dt_s (and the CLI's --rate), and names its own parameter
    from puncture_rt.core.errors import UsageError

    with pytest.raises(UsageError, match=r"^rate_hz="):
        with_rate(_cfg(rig=tolerant_rig), rate)


def _check_recording(path, summary, rate_hz: float, duration_s: float) -> None:
    rec = read_recording(path)
    assert rec.truncated is False
    s = rec.samples
    assert len(s) == summary["ticks"] == summary["samples_emitted"]
    assert s["seq"].tolist() == list(range(len(s)))  # every executed tick, contiguous
    assert summary["ring"]["sample_drops"] == 0 and summary["io"]["seq_gaps"] == 0
    running = int(np.count_nonzero(s["state"] == int(State.RUNNING)))
    t = summary["timing"]
    assert running == t["running_ticks"]
    assert running + t["running_missed_periods"] == round(rate_hz * duration_s)
    assert (s["lateness_ns"] >= 0).all()
    meta = rec.metadata["summary"]
    assert "lateness_p99_us" in meta["timing"] and "read" in meta["parts"]
    assert rec.metadata["run"]["clock"] == "fixed_rate"
    assert summary["recording_complete"] is True


def test_realtime_run_records_every_tick(tmp_path, tolerant_rig) -> None:
    out = tmp_path / "rt.mcap"
    summary = run(_cfg(rig=tolerant_rig), controller=ControllerName("artdic"), duration_s=2.0, out_path=out, rt=False)
    assert summary.final_state == "finished", summary.fault
    _check_recording(out, summary, 10_000.0, 2.0)
    for part in ("read", "control", "write", "handoff"):
        assert set(summary["parts"][part]) >= {"last_us", "mean_us", "max_us"}


def test_realtime_run_20khz(tmp_path, tolerant_rig) -> None:
    out = tmp_path / "rt20.mcap"
    summary = run(_cfg(rig=tolerant_rig), controller=ControllerName("artdic"), duration_s=1.0, rate_hz=20_000.0,
                  out_path=out, rt=False)
    assert summary["rate_hz"] == pytest.approx(20_000.0)
    assert summary.final_state == "finished", summary.fault
    _check_recording(out, summary, 20_000.0, 1.0)


def test_late_tick_fault_trips_the_watchdog(tmp_path, tolerant_rig) -> None:
    out = tmp_path / "late.mcap"
    # the other checks opened wide (a loaded host's own stalls once tripped the force limit first)
    cfg = _cfg("supervisor.blackbox_samples=500", "supervisor.success_min=0.0",
        # a 300 ms stall against a 100 ms watchdog: this VM's own stalls rarely reach that
        "supervisor.missed_deadlines_max=1000",
        'faults=[{kind="late_tick", at_s=0.4, duration_s=0.05, value=300.0}]', rig=tolerant_rig)  # 50 ms: a skip cannot miss it
    summary = run(cfg, controller=ControllerName("artdic"), duration_s=1.0, out_path=out, rt=False)
    assert summary["final_state"] == "fault"
    assert summary["fault"]["check"] == "watchdog_missed_deadlines"
    assert summary["fault"]["value"] >= summary["fault"]["limit"]
    rec = read_recording(out)
    fault = [e for e in rec.events if e["kind"] == "fault"][0]
    bb = fault["detail"]["blackbox"]
    assert bb["last_seq"] == fault["seq"] and bb["last_seq"] - bb["first_seq"] == min(500, fault["seq"])
    seqs = set(rec.samples["seq"].tolist())
    assert all(q in seqs for q in range(bb["first_seq"], bb["last_seq"] + 1))
    assert rec.samples["state"][-1] == int(State.FAULT)


def test_io_process_death_stops_the_loop_safely(tmp_path, tolerant_rig) -> None:
    out = tmp_path / "dead.mcap"

    def killer() -> None:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            kids = [p for p in mp.active_children() if p.name == "puncture-rt-io"]
            if kids and out.exists():
                time.sleep(0.5)
                kids[0].kill()
                return
            time.sleep(0.05)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    summary = run(_cfg(rig=tolerant_rig), controller=ControllerName("artdic"), duration_s=5.0, out_path=out,
                  rt=False)
    th.join(timeout=5)
    assert summary["final_state"] == "finished"
    assert "I/O process died" in summary["stop_reason"]
    assert summary["recording_complete"] is False
    assert summary["timing"]["running_ticks"] < 5.0 * 10_000


def test_remote_stop_over_zenoh_with_access_control(tmp_path, tolerant_rig) -> None:
    from _net import free_port
    from _remote_operator import SERVICE_ZENOH, Operator, service_overrides
    from puncture_rt.telemetry.commands import send_command

    port = free_port()
    cfg = _cfg("telemetry.enabled=true", "telemetry.commands_enabled=true", "telemetry.rig_name=rtcmd",
               rig=tolerant_rig)
    assert cfg.run.telemetry.enabled  # the later override wins over QUIET's
    out = tmp_path / "remote.mcap"

    def script(sess) -> None:
        time.sleep(1.5)
        for _ in range(20):  # until the loop reacts (declarations take a moment to propagate)
            send_command(sess, "rtcmd", "stop", request_id="t1", sender="test")
            time.sleep(0.25)
            if not any(p.name == "puncture-rt-io" for p in mp.active_children()):
                break

    with Operator(port, out, script):
        summary = run(cfg, controller=ControllerName("artdic"), duration_s=20.0, out_path=out, rt=False,
                      zenoh_config=str(SERVICE_ZENOH), zenoh_overrides=service_overrides(port))
    assert summary["telemetry"]["ok"] is True, summary["telemetry"]
    assert summary["stop_reason"] == "remote stop"
    assert summary["final_state"] == "finished" and summary["remote_commands"] == 1
    rec = read_recording(out)
    stops = [e for e in rec.events if e["kind"] == "transition" and e["detail"].get("to") == "stopping"]
    assert stops and stops[0]["detail"]["reason"] == "remote"


def test_tick_only_timing_times_the_tick_alone(tmp_path, tolerant_rig) -> None:
    # scripts/bench_loop.py's tick compute figure: no part stamps inside the measured tick
    summary = run(_cfg(rig=tolerant_rig), controller=ControllerName("artdic"), duration_s=0.3,
                  out_path=tmp_path / "tick.mcap", rt=False, timing="tick")
    assert summary.final_state == "finished", summary.fault
    parts = summary["parts"]
    assert parts["tick"]["count"] > 0 and parts["tick"]["median_us"] > 0
    assert all(parts[p]["count"] == 0 for p in ("read", "control", "write", "handoff"))

"""``run`` (service/realtime.py) reports what it did: metrics equal to ``replay metrics``, log times
that are the samples' wall times, the watchdog policy of the backend and its advice.

No wall-clock bound is asserted: the log-time test only checks causality (no sample is
stamped before the clock was started, none after the run returned) and the exact relation
``log_time = start_time_ns + t_ns``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES, WatchdogPolicy
from puncture_rt.core.errors import UsageError
from puncture_rt.recording.reader import read_recording
from puncture_rt.replay.metrics import metrics as replay_metrics
from puncture_rt.run.summary import RunSummary
from puncture_rt.service.realtime import run
from puncture_rt.service.watchdog import TOLERANT_STALL_S, resolve_watchdog, watchdog_advice

QUIET = ["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES]
#: the force and position limits opened, the watchdogs left to the policy under test
OPEN_LIMITS = ["telemetry.enabled=false",
               *(o for o in SUPERVISOR_OFF_OVERRIDES if not o.startswith(("supervisor.missed", "supervisor.success")))]


def _cfg(rig: Path, *extra: str) -> Any:
    return resolve("configs/paper-cosine.toml", rig_path=rig, overrides=[*QUIET, *extra])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunSummary, Path, int, int]:
    from conftest import tolerant_rig_text

    d = tmp_path_factory.mktemp("rt")
    rig = d / "tolerant.toml"
    rig.write_text(tolerant_rig_text())
    out = d / "run.mcap"
    wall: list[int] = []
    summary = run(_cfg(rig), controller=ControllerName("artdic"), duration_s=0.6, out_path=out, rt=False,
                  on_start=lambda _info: wall.append(time.time_ns()))
    return summary, out, wall[0], time.time_ns()


def _blocks(d: dict[str, Any]) -> dict[str, Any]:
    return {"overall": d["overall"], "phases": d["phases"]}


def test_metrics_in_summary_json_and_file_equal_replay_metrics(recorded) -> None:
    summary, out, _w0, _w1 = recorded
    assert summary.final_state == "finished", summary.fault
    assert summary.overall is not None and summary.overall.samples > 0
    assert summary.phases, "per-phase metrics missing"
    replayed = replay_metrics(out)
    assert _blocks(summary.to_dict()) == _blocks(replayed)
    meta = read_recording(out).metadata["summary"]
    assert _blocks(meta) == _blocks(replayed)
    assert RunSummary.from_dict(meta) == summary  # the file holds the very summary returned


def test_log_times_are_the_samples_wall_times(recorded) -> None:
    from mcap.reader import make_reader

    from puncture_rt.recording.layout import SAMPLE_TOPIC

    summary, out, wall_before_clock, wall_after = recorded
    rec = read_recording(out)
    t_ns = rec.samples["t_ns"]
    with open(out, "rb") as f:
        logs = [m.log_time for _s, _c, m in make_reader(f).iter_messages(topics=[SAMPLE_TOPIC], log_time_order=False)]
    assert len(logs) == len(t_ns)
    start = rec.metadata["run"]["start_time_ns"]
    assert start == summary["start_time_ns"]
    assert all(lt == start + int(t) for lt, t in zip(logs, t_ns))
    # the clock starts after on_start (the command's own start is 1-3 s earlier, with the I/O spawn)
    assert logs[0] >= wall_before_clock - 1_000_000
    assert logs[-1] <= wall_after


def test_timing_parts_printed_only_when_measured(recorded) -> None:
    summary, _out, _w0, _w1 = recorded
    rt = summary.realtime
    assert rt is not None and rt.parts is not None
    measured = rt.measured_parts()
    assert set(measured) <= set(rt.parts)
    assert all(p.count > 0 for p in measured.values())
    assert all(rt.parts[k].count == 0 for k in set(rt.parts) - set(measured))
    assert "tick" in measured


def test_summary_has_no_untyped_parts() -> None:
    from pydantic import BaseModel

    from puncture_rt.run import summary as S

    for name in dir(S):
        obj = getattr(S, name)
        if isinstance(obj, type) and issubclass(obj, BaseModel) and obj.__module__ == S.__name__:
            assert obj.model_config.get("extra") == "forbid", name
            for fname, f in obj.model_fields.items():
                assert "Any" not in str(f.annotation), (name, fname, f.annotation)


def test_realtime_report_refuses_unknown_keys() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        RunSummary.from_dict({"controller": "artdic", "scenario": "s", "rig": "r", "clock": "fixed_rate",
                              "final_state": "finished", "rate_hz": 1e4, "overrun": "skip", "bogus": 1})


# ---------------------------------------------------------------- watchdog policy
class _Hardware:
    late_ticks_harmless = False


class _Sim:
    late_ticks_harmless = True


def test_auto_watchdog_is_tolerant_on_the_sim_and_strict_on_hardware(tolerant_rig: Path) -> None:
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig, overrides=["telemetry.enabled=false"])
    sim_cfg, wd = resolve_watchdog(cfg, _Sim())  # type: ignore[arg-type]
    assert wd.policy is WatchdogPolicy.TOLERANT
    assert wd.missed_deadlines_max == round(TOLERANT_STALL_S / cfg.run.gains.dt_s)
    assert sim_cfg.run.supervisor.missed_deadlines_max == wd.missed_deadlines_max
    assert sim_cfg.run.supervisor.success_min == 0.0
    hw_cfg, wd = resolve_watchdog(cfg, _Hardware())  # type: ignore[arg-type]
    assert wd.policy is WatchdogPolicy.STRICT and hw_cfg is cfg
    assert wd.missed_deadlines_max == cfg.run.supervisor.missed_deadlines_max == 20


def test_watchdog_keeps_limits_the_user_wrote(tolerant_rig: Path) -> None:
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig,
                  overrides=["telemetry.enabled=false", "supervisor.missed_deadlines_max=7"])
    out, wd = resolve_watchdog(cfg, _Sim())  # type: ignore[arg-type]
    assert wd.policy is WatchdogPolicy.TOLERANT and wd.missed_deadlines_max == 7
    assert out.run.supervisor.missed_deadlines_max == 7 and out.run.supervisor.success_min == 0.0


def test_watchdog_strict_on_request_and_tolerant_refused_on_hardware(tolerant_rig: Path) -> None:
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig,
                  overrides=["telemetry.enabled=false", "loop.watchdog=strict"])
    assert resolve_watchdog(cfg, _Sim())[1].missed_deadlines_max == 20  # type: ignore[arg-type]
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig,
                  overrides=["telemetry.enabled=false", "loop.watchdog=tolerant"])
    with pytest.raises(UsageError, match="loop.watchdog"):
        resolve_watchdog(cfg, _Hardware())  # type: ignore[arg-type]


def test_watchdog_fault_says_what_to_do_next() -> None:
    a = watchdog_advice("watchdog_missed_deadlines", policy="strict", limit=20, rate_hz=10_000)
    assert a is not None and "docs/realtime.md" in a and "latency-test --rate 10000" in a
    assert "supervisor.missed_deadlines_max" in a and "(now 20)" in a
    b = watchdog_advice("watchdog_success_rate", policy="tolerant", limit=0.5, rate_hz=10_000)
    assert b is not None and "supervisor.success_min" in b
    assert watchdog_advice("force_limit", policy="strict", limit=1.0, rate_hz=10_000) is None


@pytest.mark.parametrize("check", ["chatter", "saturation", "force_error_envelope"])
def test_a_session_check_on_a_starved_loop_names_the_host(check: str) -> None:
    # measured: `run --no-rt` at load 4 missed 70 % of its periods, and the law chattered to 10.6 V
    a = watchdog_advice(check, policy="tolerant", limit=10.0, rate_hz=10_000, missed_share=0.7, max_in_row=138)
    assert a is not None and "70 % of the periods" in a and "138 in a row" in a and "--no-rt" in a
    assert "Real-time host recipe" in a
    # a loop that kept its periods: the law's own fault, no host advice
    assert watchdog_advice(check, policy="tolerant", limit=10.0, rate_hz=10_000, missed_share=0.01,
                           max_in_row=3) is None
    assert watchdog_advice("force_limit", policy="tolerant", limit=1.0, rate_hz=10_000, missed_share=0.7) is None


def test_strict_watchdog_run_on_a_stall_trips_with_advice(tolerant_rig: Path, tmp_path: Path) -> None:
    # a 5 ms late_tick at 10 kHz is 50 missed periods: past the strict 20, far below the tolerant 10 000
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig,
                  overrides=[*OPEN_LIMITS, "loop.watchdog=strict",
                             "faults=[{kind='late_tick', at_s=0.2, duration_s=0.0001, value=5.0}]"])
    s = run(cfg, controller=ControllerName("artdic"), duration_s=0.5, out_path=tmp_path / "w.mcap", rt=False)
    assert s.fault is not None and s.fault.check == "watchdog_missed_deadlines"
    assert s.realtime is not None and s.realtime.watchdog == "strict"
    assert s.realtime.advice is not None and "Real-time host recipe" in s.realtime.advice


def test_tolerant_watchdog_run_on_a_stall_finishes_and_counts(tolerant_rig: Path, tmp_path: Path) -> None:
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig,
                  overrides=[*OPEN_LIMITS,
                             "faults=[{kind='late_tick', at_s=0.2, duration_s=0.0001, value=5.0}]"])
    s = run(cfg, controller=ControllerName("artdic"), duration_s=0.5, out_path=tmp_path / "t.mcap", rt=False)
    rt = s.realtime
    assert rt is not None and rt.watchdog == "tolerant" and rt.missed_deadlines_max == 10_000
    if s.fault is not None:  # the host itself may stall 1 s; then it must be the watchdog saying so
        assert s.fault.check == "watchdog_missed_deadlines", s.fault
        return
    assert s.final_state == "finished"
    # a 5 ms stall from inside a tick passes 50 deadlines or, when it starts late in its period,
    # 49 whole ones before the tick that ends it (which then runs late): never fewer
    assert rt.timing.missed_periods >= 49 and rt.timing.max_consecutive_missed >= 49
    meta = read_recording(tmp_path / "t.mcap").metadata["summary"]
    assert meta["timing"]["missed_periods"] == rt.timing.missed_periods


# ---------------------------------------------------------------- a session of cycles (run --wait-for-start)
def test_session_serves_cycles_each_to_its_own_file(tmp_path: Path, tolerant_rig: Path) -> None:
    """start → a cycle runs to its own file → armed again → start → … ; a stop while armed ends the session."""
    from _net import free_port
    from _remote_operator import SERVICE_ZENOH, Operator, outcome, send_until, service_overrides

    from puncture_rt.core.lifecycle import State
    from puncture_rt.service.realtime import cycle_path

    port = free_port()
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig, overrides=[
        *QUIET, "telemetry.enabled=true", "telemetry.commands_enabled=true", "telemetry.rig_name=sessrig"])
    out = tmp_path / "sess.mcap"
    outcomes: list[tuple[str, str]] = []
    cycles: list[RunSummary] = []

    def accepted(sess: Any, cmd: str) -> None:  # until the rig answers and the lifecycle allows it
        r = send_until(sess, "sessrig", cmd, lambda r: outcome(r) == "command_accepted",
                       request_id=f"{cmd}{len(outcomes)}")
        if r is not None and outcome(r) == "command_accepted":
            outcomes.append((cmd, "command_accepted"))

    def script(sess: Any) -> None:
        accepted(sess, "start")          # cycle 1
        accepted(sess, "start")          # refused while cycle 1 runs, then cycle 2
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(cycles) < 2:
            time.sleep(0.1)
        accepted(sess, "stop")           # cycle 3 armed: the session ends

    with Operator(port, cycle_path(out, 1), script, stop_rig="sessrig"):
        last = run(cfg, controller=ControllerName("artdic"), duration_s=0.3, out_path=out, rt=False,
                   zenoh_config=str(SERVICE_ZENOH), zenoh_overrides=service_overrides(port),
                   wait_for_start=True, cycles=None, on_cycle=cycles.append)
    assert outcomes == [("start", "command_accepted"), ("start", "command_accepted"), ("stop", "command_accepted")]
    assert [c.realtime.cycle for c in cycles if c.realtime] == [1, 2, 3] and last == cycles[-1]
    for c in cycles[:2]:
        assert c.final_state == "finished" and c.stop_reason == "scenario complete", c
        assert c.overall is not None and c.overall.samples > 0
    third = cycles[2]
    assert (third.overall is None or third.overall.samples == 0) and third.stop_reason == "remote stop"
    for i, c in enumerate(cycles, start=1):
        f = cycle_path(out, i)
        assert c.out == str(f)
        rec = read_recording(f)
        assert rec.truncated is False and rec.metadata["run"]["cycle"] == i
        assert rec.samples["seq"].tolist() == list(range(len(rec.samples)))  # each cycle from seq 0
        tr = [(e["detail"]["from"], e["detail"]["to"]) for e in rec.events if e["kind"] == "transition"]
        want = [("configured", "armed"), ("armed", "running"), ("running", "stopping"), ("stopping", "finished")]
        assert tr == (want if i < 3 else [("configured", "armed"), ("armed", "finished")]), (i, tr)
        assert _blocks(read_recording(f).metadata["summary"]) == _blocks(c.to_dict())
        assert c.realtime is not None and c.realtime.recording_complete is True, str(c.realtime.model_dump(
            include={"io", "ring", "io_error", "io_dead", "recording_error", "loop_lost"}))[:3000]
        assert int(rec.samples["state"][-1]) == int(State.FINISHED if i < 3 else State.ARMED)  # armed → finished: no tick
    assert not cycle_path(out, 4).exists()
    # each cycle a fresh embryo on its own clock: the plant moves in cycle 2 as in cycle 1 (not frozen
    # until the new clock passes the old one's time, when it moves by the sensor's noise only). Not
    # "as much": a loaded host starves one cycle more than the other (30.5 against 12.1 µm seen).
    x = [read_recording(cycle_path(out, i)).samples for i in (1, 2)]
    moved = [float(np.ptp(s["x_um"][s["state"] == int(State.RUNNING)])) for s in x]
    assert moved[1] > 0.1 * moved[0] > 0, moved


def test_live_gain_change_over_zenoh_is_validated_applied_and_recorded(tmp_path: Path, tolerant_rig: Path) -> None:
    """`cmd set gains.k1=20`: accepted and recorded with old and new; an out-of-bounds value is refused with why."""
    from _net import free_port
    from _remote_operator import SERVICE_ZENOH, Operator, send_until, service_overrides

    port = free_port()
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig, overrides=[
        *QUIET, "telemetry.enabled=true", "telemetry.commands_enabled=true", "telemetry.rig_name=gainrig"])
    out = tmp_path / "gain.mcap"
    results: list[Any] = []

    def script(sess: Any) -> None:
        for cmd, assignment in (("set", "gains.k1=20"), ("set", "gains.k1=-5"), ("start", None)):
            r = send_until(sess, "gainrig", cmd, lambda r: r.event is not None, request_id=f"{cmd}{len(results)}",
                           assignment=assignment)
            if r is not None and r.event is not None:
                results.append(r)

    with Operator(port, out, script, stop_rig="gainrig"):
        s = run(cfg, controller=ControllerName("artdic"), duration_s=0.3, out_path=out, rt=False,
                zenoh_config=str(SERVICE_ZENOH), zenoh_overrides=service_overrides(port), wait_for_start=True)
    assert [r.accepted for r in results] == [True, False, True], [r.message() for r in results]
    assert "greater than 0" in (results[1].reason or "")
    assert s.final_state == "finished" and s.remote_commands == 2
    changes = [e for e in read_recording(out).events if e["kind"] == "gain_change"]
    assert len(changes) == 1
    d = changes[0]["detail"]
    assert (d["key"], d["old"], d["new"]) == ("gains.k1", cfg.run.gains.k1, 20.0)

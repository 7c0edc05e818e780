"""simulate → record → replay: nothing lost, deterministic, summaries agree; the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from puncture_rt.analysis.metrics import running_samples
from puncture_rt.cli.main import app
from puncture_rt.config import laws
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.core.lifecycle import State
from puncture_rt.run.clocks.lockstep import simulate
from puncture_rt.recording.reader import read_recording
from puncture_rt.replay.metrics import metrics

runner = CliRunner()


@pytest.fixture(scope="module")
def puncture_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, Path]:
    root = Path(__file__).resolve().parent.parent
    out = tmp_path_factory.mktemp("sim") / "puncture.mcap"
    cfg = resolve(root / "configs" / "cell-puncture.toml")
    return simulate(cfg, controller=ControllerName.ARETDIC_I, out_path=out), out


def test_round_trip_loses_nothing(puncture_run: tuple[object, Path]) -> None:
    res, out = puncture_run
    rec = read_recording(out)
    assert not rec.truncated
    s = rec.samples
    assert len(s) == res.summary["samples_recorded"] == len(res.samples)
    assert np.array_equal(s["seq"], np.arange(len(s)))                  # every seq present
    assert s.tobytes() == res.samples.tobytes()                           # values bit-equal
    assert rec.phase_names == ["penetration", "injection", "retraction", "settle"]
    n_running = int(np.sum(s["state"] == int(State.RUNNING)))
    stop = next(e for e in rec.events if e["kind"] == "transition" and e["detail"]["to"] == "stopping")
    assert n_running == stop["t_ns"] // 100_000                          # rate × running time
    assert np.all(np.diff(s["t_ns"]) == 100_000)                          # lockstep: exactly Δt


def test_recording_holds_config_events_and_summary(puncture_run: tuple[object, Path]) -> None:
    res, out = puncture_run
    rec = read_recording(out)
    run_md = rec.metadata["run"]
    assert json.dumps(run_md)  # JSON-decoded metadata
    flat = json.dumps(run_md)
    assert "aretdic_i" in flat and "embryo" in flat                      # resolved run + rig
    kinds = [e["kind"] for e in rec.events]
    assert kinds.count("phase") == 4
    ends = [e["detail"]["reason"] for e in rec.events if e["kind"] == "phase_end"]
    assert ends == ["force_drop", "duration", "duration"]                # the chorion gave way
    assert "transition" in kinds
    assert rec.metadata["summary"]["overall"] == res.summary["overall"]


def test_phase_change_sets_position_control(puncture_run: tuple[object, Path]) -> None:
    res, _ = puncture_run
    s = running_samples(res.samples)
    inj = s[s["phase"] == 1]
    assert np.all(inj["k_f"] == 0.0)                                     # k_f → 0 for injection
    assert np.all(inj["x_ref_um"] == inj["x_ref_um"][0])                 # position held
    assert np.all(s[s["phase"] == 0]["k_f"] == 10000.0)


def test_replay_metrics_equal_simulate_summary(puncture_run: tuple[object, Path]) -> None:
    res, out = puncture_run
    m = metrics(out)
    assert m["overall"] == res.summary["overall"]
    assert m["phases"] == res.summary["phases"]


def test_puncture_is_detected_before_the_ramp_ends(puncture_run: tuple[object, Path]) -> None:
    res, _ = puncture_run
    pen = running_samples(res.samples)
    pen = pen[pen["phase"] == 0]
    assert len(pen) < 15_000                                              # ended before 1.5 s
    assert pen["f_un"].max() > 600.0                                      # near the 650 µN chorion
    assert res.summary["phases"]["penetration"]["force"]["rmse_uN"] < 50.0


def test_duration_caps_the_run() -> None:
    res = simulate(resolve(None), controller=ControllerName.ARTDIC, duration_s=0.05)
    assert int(np.sum(res.samples["state"] == int(State.RUNNING))) == 500
    longer = simulate(resolve(root_cfg("paper-step-kf")), controller=ControllerName.ARTDIC, duration_s=3.2)
    assert int(np.sum(longer.samples["state"] == int(State.RUNNING))) == 32_000   # last phase runs on


def root_cfg(name: str) -> Path:
    return Path(__file__).resolve().parent.parent / "configs" / f"{name}.toml"


def test_deterministic_for_a_seed() -> None:
    cfg = resolve(None)
    a = simulate(cfg, duration_s=0.2, controller=ControllerName.ARTDIC).samples
    b = simulate(cfg, duration_s=0.2, controller=ControllerName.ARTDIC).samples
    c = simulate(resolve(None, overrides=["seed=7"]), duration_s=0.2, controller=ControllerName.ARTDIC).samples
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a["f_un"], c["f_un"])


@pytest.mark.parametrize("name", laws.names())
def test_every_controller_runs_on_the_sim_rig(name: str) -> None:
    """Every registered law (config.laws), the PID included, runs the default scenario to the end."""
    res = simulate(resolve(None), controller=name, duration_s=0.1)
    assert res.summary["controller"] == name
    if name == "tdic":
        # with the paper's impedance TDIC bangs between the rails from its first ticks, and the
        # supervisor's chatter check stops it (issue 19, docs/session.md)
        assert res.summary.fault is not None and res.summary.fault.check == "chatter"
        return
    assert res.summary["overall"]["samples"] == 1000


def test_cli_simulate_json(tmp_path: Path) -> None:
    out = tmp_path / "r.mcap"
    r = runner.invoke(app, ["simulate", "--controller", "artdic", "--duration", "0.2", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["overall"]["samples"] == 2000 and d["controller"] == "artdic"
    r = runner.invoke(app, ["replay", "metrics", str(out), "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["overall"] == d["overall"]
    r = runner.invoke(app, ["replay", "info", str(out), "--json"])
    assert r.exit_code == 0 and json.loads(r.stdout)["samples"] >= 2000
    csv = tmp_path / "r.csv"
    r = runner.invoke(app, ["replay", "export", str(out), "--csv", str(csv)])
    assert r.exit_code == 0 and csv.read_text().count("\n") >= 2001


@pytest.mark.parametrize("args,needle", [
    (["simulate", "--controller", "pd_x"], "pd_x"),
    (["simulate", "--duration", "-1"], "--duration"),
    (["simulate", "--set", "gains.rho=2"], "gains.rho"),
    (["simulate", "nope.toml"], "file not found"),
    (["replay", "info", "nope.mcap"], "nope.mcap"),
])
def test_cli_bad_input_exit_2_no_traceback(args: list[str], needle: str) -> None:
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    assert needle in r.output
    assert "Traceback" not in r.output


def test_sigint_during_simulate_stops_in_order_with_a_finalized_file(tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "int.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "puncture_rt.cli.main", "simulate", "--duration", "600",
                             "-c", "artdic", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.monotonic() + 60
    # the recording is written to a temporary file beside --out and renamed once finalized
    while not list(tmp_path.glob(".int.mcap.*")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    rec = read_recording(out)
    assert not rec.truncated
    assert rec.metadata["summary"]["interrupted"] is True
    assert np.array_equal(rec.samples["seq"], np.arange(len(rec.samples)))
    assert int(rec.samples["state"][-1]) == int(State.FINISHED)
    reasons = [e["detail"].get("reason") for e in rec.events if e["kind"] == "transition"]
    assert "SIGINT" in reasons


def test_a_slow_stop_ramp_runs_to_the_end() -> None:
    """The lockstep loop's bound is derived from the ramp; a fixed bound once cut a slow ramp short."""
    # ~90 V at the stop, ramped at 5 V/s: ~18 s, more than the old fixed bound of 11·ticks + 100 000
    cfg = resolve(root_cfg("paper-step-kf"), overrides=["supervisor.stop_slew_V_per_s=5.0"])
    res = simulate(cfg, controller=ControllerName.ARTDIC, duration_s=0.1)
    s = res.samples
    assert int(np.sum(s["state"] == int(State.STOPPING))) > 11 * 1_000 + 100_000
    assert res.summary["final_state"] == "finished"
    assert int(s["state"][-1]) == int(State.FINISHED) and s["u_v"][-1] == pytest.approx(0.0)


# --- faults in the loop, as simulate sees them ----------------------------------------------

def _sim_faulted(*overrides: str, duration_s: float = 0.6):
    cfg = resolve(root_cfg("paper-cosine"), overrides=["telemetry.enabled=false", *overrides])
    return simulate(cfg, controller=ControllerName.ARTDIC, duration_s=duration_s)


@pytest.mark.parametrize("replay", [False, True])
def test_late_tick_stalls_the_lockstep_clock_and_trips_the_watchdog(replay: bool) -> None:
    """simulate used to ignore late_tick; now the stall skips deadlines as the fixed-rate clock does
    (on the lockstep clock, and on top of a replayed schedule)."""
    from puncture_rt.run.clocks.lockstep import stall_schedule

    cfg = resolve(root_cfg("paper-cosine"), overrides=[
        "telemetry.enabled=false", "supervisor.blackbox_samples=500",
        'faults=[{kind="late_tick", at_s=0.3, duration_s=0.0001, value=5.0}]'])
    res = simulate(cfg, controller=ControllerName.ARTDIC, duration_s=0.6,
                   tick_schedule=stall_schedule(100_000, 4000, {}) if replay else None)
    s = res.summary
    assert s.clock == ("replay" if replay else "lockstep")
    assert s.final_state == "fault" and s.fault is not None
    assert s.fault.check == "watchdog_missed_deadlines" and s.fault.value == 50.0  # 5 ms at 10 kHz
    assert s.missed_periods == 50
    t = res.samples["t_ns"]
    assert int(np.max(np.diff(t))) == 51 * 100_000                        # the gap is in the record
    fault = next(e for e in res.events if e["kind"] == "fault")
    bb = fault["detail"]["blackbox"]                                     # the black box, as in `run`
    assert bb == {"first_seq": fault["seq"] - 500, "last_seq": fault["seq"], "samples": 501}
    seqs = set(res.samples["seq"].tolist())
    assert all(q in seqs for q in range(bb["first_seq"], bb["last_seq"] + 1))


def test_write_error_leaves_the_output_safe_and_records_the_safe_write() -> None:
    """After a write error the run used to end with its last sample at ~100 V in FAULT."""
    from puncture_rt.core.sample import FLAG_WRITE_ERROR

    res = _sim_faulted('faults=[{kind="write_error", at_s=0.3, duration_s=0.02}]')
    s = res.summary
    assert s.fault is not None and s.fault.check == "hal_write_error"
    smp = res.samples
    fault = smp[smp["state"] == int(State.FAULT)]
    before = smp[smp["state"] == int(State.RUNNING)]["u_v"][-1]
    assert abs(before) > 1.0                                             # the output was live
    # while the DAQ refuses writes the output holds, and every such sample says so
    failing = fault[(fault["flags"] & FLAG_WRITE_ERROR) != 0]
    assert len(failing) == 200 and np.all(failing["u_v"] == before)
    # then the safe write goes through, is recorded, and the run ends there
    assert fault["u_v"][-1] == pytest.approx(0.0) and (int(fault["flags"][-1]) & FLAG_WRITE_ERROR) == 0
    assert s.output_safe and len(fault) == 201


def test_summary_is_typed_and_its_json_form_round_trips() -> None:
    from puncture_rt.run.summary import RunSummary

    res = simulate(resolve(None), controller=ControllerName.ARTDIC, duration_s=0.05)
    s = res.summary
    assert isinstance(s, RunSummary) and s.clock == "lockstep" and s.overall is not None
    assert s.overall.samples == 500 and s.phases["track"].index == 0
    d = s.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert RunSummary.from_dict(d) == s
    assert d["overall"] == s["overall"] and "index" not in d["overall"]  # the flat JSON shape


# --- host stalls: the gap policy -------------------------------------------------------------

#: a burst of four host stalls of 1.1–2.5 ms within 8 ticks at 0.5 s (10 kHz), the pattern
#: that destabilized a recorded run (docs/realtime.md)
_BURST = {5000: 1_100_000, 5002: 2_500_000, 5005: 1_800_000, 5007: 2_200_000}


@pytest.mark.parametrize("policy,survives", [("off", False), ("hold", True)])
def test_a_stall_burst_replayed_in_lockstep(policy: str, survives: bool) -> None:
    from puncture_rt.run.clocks.lockstep import stall_schedule

    cfg = resolve(root_cfg("paper-cosine"), overrides=["telemetry.enabled=false", f"loop.gap_policy={policy}",
                                                        "supervisor.missed_deadlines_max=120"])
    res = simulate(cfg, controller=ControllerName.ARTDIC, duration_s=0.8,
                   tick_schedule=stall_schedule(100_000, 8010, _BURST))
    s = res.summary
    assert s.clock == "replay" and s.gap_ticks >= 1
    assert (s.final_state == "finished") is survives, s.fault
    if survives:
        assert s.missed_periods == 11 + 25 + 18 + 22 and s.gap_ticks == 4
        run = running_samples(res.samples)
        after = run[run["t_s"] > 0.55]
        assert np.sqrt(np.mean((after["f_un"] - after["f_ref_un"]) ** 2)) < 50.0
    else:
        assert s.fault is not None and 0.5 < s.fault.t_ns * 1e-9 < 0.52  # within the burst's aftermath


def test_tick_times_of_a_recording_give_back_its_schedule() -> None:
    from puncture_rt.run.clocks.lockstep import stall_schedule, tick_times

    sched = stall_schedule(100_000, 100, {10: 350_000, 11: 100_000, 50: 1_000_000})
    arr = np.zeros(len(sched), dtype=res_dtype())
    arr["t_ns"] = [t.t_ns for t in sched]
    arr["lateness_ns"] = [t.lateness_ns for t in sched]
    assert tick_times(arr, 100_000) == sched
    assert [t.missed for t in sched if t.missed] == [3, 1, 10]


def res_dtype():  # type: ignore[no-untyped-def]
    from puncture_rt.core.sample import SAMPLE_DTYPE

    return SAMPLE_DTYPE


def test_a_write_error_that_outlasts_the_wait_is_reported_not_hidden() -> None:
    res = _sim_faulted('faults=[{kind="write_error", at_s=0.3, duration_s=5.0}]')
    s = res.summary
    assert s.fault is not None and s.fault.check == "hal_write_error"
    assert s.output_safe is False and s.to_dict()["output_safe"] is False
    last = res.samples[-1]
    assert int(last["state"]) == int(State.FAULT) and abs(last["u_v"]) > 1.0  # the held output, as it is


def test_simulate_says_which_adaptation_it_used() -> None:
    """The demo runs ARETDIC with the shipped (bounded) adaptation and says so; eq. 27 verbatim is one --set away."""
    res = runner.invoke(app, ["simulate", "--duration", "0.05"])
    assert res.exit_code == 0, res.output
    assert "adaptation projection" in res.output and "final state finished" in res.output
    res = runner.invoke(app, ["simulate", "--duration", "0.05", "--set", "gains.adaptation=paper", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["adaptation"]["law"] == "paper"


def test_a_fault_line_gives_units_time_and_seq() -> None:
    res = runner.invoke(app, ["simulate", "--duration", "0.2", "--controller", "tdic"])
    assert res.exit_code == 0, res.output  # a supervisor fault is a result of simulate
    line = next(x for x in res.output.splitlines() if x.startswith("FAULT "))
    assert line.startswith("FAULT chatter: ") and " V > 10 V at t = " in line and "(seq " in line

"""The lifecycle: allowed transitions, out-of-order commands, latched fault, events, stop ramp."""

from __future__ import annotations

import pytest

from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.core.errors import LifecycleError
from puncture_rt.core.lifecycle import Command, Lifecycle, State
from puncture_rt.run.sinks import BlockSink
from puncture_rt.tick.compose import build_body


def test_happy_path() -> None:
    lc = Lifecycle()
    assert lc.apply(Command.ARM) == (State.CONFIGURED, State.ARMED)
    assert lc.apply(Command.START) == (State.ARMED, State.RUNNING)
    assert lc.apply(Command.STOP) == (State.RUNNING, State.STOPPING)
    assert lc.apply(Command.FINISH) == (State.STOPPING, State.FINISHED)


@pytest.mark.parametrize(("setup", "bad"), [
    ([], Command.START),
    ([], Command.STOP),
    ([Command.ARM], Command.ARM),
    ([Command.ARM, Command.START], Command.START),
    ([Command.ARM, Command.START], Command.RECOVER),
    ([Command.ARM, Command.START, Command.STOP, Command.FINISH], Command.START),
])
def test_out_of_order_is_rejected(setup: list[Command], bad: Command) -> None:
    lc = Lifecycle()
    for c in setup:
        lc.apply(c)
    before = lc.state
    assert not lc.allowed(bad)
    with pytest.raises(LifecycleError) as err:
        lc.apply(bad)
    assert lc.state is before
    assert err.value.command == bad.value and err.value.state == before.name.lower()


def test_fault_is_latched_until_recover() -> None:
    lc = Lifecycle()
    lc.apply(Command.ARM)
    lc.apply(Command.START)
    lc.apply(Command.TRIP)
    for c in (Command.START, Command.STOP, Command.ARM):
        with pytest.raises(LifecycleError):
            lc.apply(c)
    assert lc.apply(Command.RECOVER) == (State.FAULT, State.ARMED)


def _body():
    events: list[tuple[str, dict[str, object]]] = []
    sink = BlockSink(lambda b: None, lambda t, s, k, d: events.append((k, d)))
    cfg = resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false"])
    body = build_body(cfg, sink, controller=ControllerName("artdic"))
    return body, events


def test_body_rejects_start_before_arm_and_records_transitions() -> None:
    body, events = _body()
    with pytest.raises(LifecycleError):
        body.command(Command.START, t_ns=0, seq=0)
    body.rig.open()
    try:
        body.command(Command.ARM, t_ns=0, seq=0)
        body.tick(0, 0)  # armed: sensors read, output safe
        assert body.u_V == body.safe_V
        body.command(Command.START, t_ns=100_000, seq=1)
        for seq in range(1, 2000):
            body.tick(seq, seq * 100_000)
        body.command(Command.STOP, t_ns=2000 * 100_000, seq=2000, reason="test")
        seq = 2000
        n_ramp = 0
        while body.state is State.STOPPING:
            body.tick(seq, seq * 100_000)
            seq += 1
            n_ramp += 1
            assert n_ramp < 10_000
        assert body.state is State.FINISHED and body.u_V == body.safe_V
    finally:
        body.rig.close()
    transitions = [(d["from"], d["to"]) for k, d in events if k == "transition"]
    assert transitions == [("configured", "armed"), ("armed", "running"), ("running", "stopping"),
                           ("stopping", "finished")]


def test_stop_ramp_is_bounded_by_slew() -> None:
    body, _ = _body()
    body.rig.open()
    try:
        body.command(Command.ARM, t_ns=0, seq=0)
        body.command(Command.START, t_ns=0, seq=0)
        body.u_V = 5.0  # as if the controller had driven the output high
        body.command(Command.STOP, t_ns=0, seq=0)
        step = 500.0 * 1e-4  # stop_slew_V_per_s × dt
        prev = body.u_V
        n = 0
        while body.state is State.STOPPING:
            body.tick(n, n * 100_000)
            assert abs(body.u_V - prev) <= step + 1e-9
            prev = body.u_V
            n += 1
        assert body.state is State.FINISHED
        assert n == pytest.approx(5.0 / step, abs=2)
    finally:
        body.rig.close()


# --- the components' lifecycle hooks -------------------------------------------------------

def _drive(ctl, n: int, seed: int, u_feedback: bool = True) -> list[tuple[float, ...]]:
    """Step ``ctl`` with a noisy contact-like input; the outputs (u, s, k̂, Ĥ, Ξ) of every step."""
    import math
    import random

    rng = random.Random(seed)
    outs = []
    for k in range(n):
        t = k * 1e-4
        x = 50.0 + 2.0 * math.sin(40.0 * t) + rng.gauss(0.0, 0.02)
        f = 300.0 + 80.0 * math.sin(25.0 * t) + rng.gauss(0.0, 0.5)
        o = ctl.step(x, f, 50.0, 0.0, 0.0, 250.0)
        if u_feedback:
            ctl.applied(max(-20.0, min(150.0, o.u_V)))
        outs.append((o.u_V, o.s, o.k_hat, o.H_hat, o.Xi))
    return outs


@pytest.mark.parametrize("name", list(ControllerName))
def test_controller_on_activate_starts_from_a_fresh_state(name: ControllerName) -> None:
    """START must not carry integrators, k̂ or the TDE history over from the last run."""
    from puncture_rt.config.run import RunConfig
    from puncture_rt.blocks.controllers import make_controller

    run = RunConfig()
    imp = run.scenario.phases[0].impedance or run.impedance
    used = make_controller(name, run.gains, imp)
    first = _drive(used, 3000, seed=1)
    assert first[-1][2] != run.gains.k_hat_initial or first[-1][1] != first[0][1]  # state did build up
    out_obj = used.out
    used.on_activate(0.0)
    assert used.out is out_obj and used.out.k_hat == run.gains.k_hat_initial
    fresh = make_controller(name, run.gains, imp)
    fresh.tde.applied(0.0)
    assert _drive(used, 500, seed=2) == _drive(fresh, 500, seed=2)  # bit-equal to a new controller


def test_start_after_recover_runs_a_fresh_controller_and_supervisor() -> None:
    events: list[tuple[str, dict[str, object]]] = []
    sink = BlockSink(lambda b: None, lambda t, s, k, d: events.append((k, d)))
    cfg = resolve("configs/paper-cosine.toml", overrides=[
        "telemetry.enabled=false", 'faults=[{kind="read_error", at_s=0.2, duration_s=0.0002}]'])
    body = build_body(cfg, sink, controller=ControllerName("artdic"))
    ctl = body.ctl
    gains = cfg.run.gains
    body.rig.open()
    try:
        body.activate()
        body.command(Command.ARM, t_ns=0, seq=0)
        body.command(Command.START, t_ns=0, seq=0)
        seq = 0
        while body.state is State.RUNNING:
            body.tick(seq, seq * 100_000)
            seq += 1
        assert body.state is State.FAULT and body.fault is not None and body.fault.check == "hal_read_error"
        assert ctl.manifold.integral != 0.0 and ctl.tde.H_hat != 0.0  # type: ignore[attr-defined]
        for _ in range(10):  # latched: START is refused, the output stays safe
            body.tick(seq, seq * 100_000)
            seq += 1
            assert body.state is State.FAULT and body.u_V == body.safe_V
        body.command(Command.RECOVER, t_ns=seq * 100_000, seq=seq, reason="test")
        assert body.fault is None and body.state is State.ARMED
        body.command(Command.START, t_ns=seq * 100_000, seq=seq)
        assert ctl.manifold.integral == 0.0 and ctl.reach.sign_integral == 0.0  # type: ignore[attr-defined]
        assert ctl.gain.k_hat == gains.k_hat_initial and ctl.tde.H_hat == 0.0
        assert body.sup._missed_run == 0 and body.sup._late_in_window == 0
        for _ in range(2000):
            body.tick(seq, seq * 100_000)
            seq += 1
        assert body.state is State.RUNNING
    finally:
        body.deactivate()
        body.rig.close()
    transitions = [(d["from"], d["to"]) for k, d in events if k == "transition"]
    assert transitions == [("configured", "armed"), ("armed", "running"), ("fault", "armed"), ("armed", "running")]


class _Operator:
    """A scripted remote operator: {tick: command}, applied through the driver's mailbox path."""

    def __init__(self, script: dict[int, Command]) -> None:
        self.script = script
        self.results: list[tuple[int, str, bool]] = []

    def poll(self, run, seq: int, t_ns: int, state: State) -> None:  # type: ignore[no-untyped-def]
        for at, cmd in list(self.script.items()):
            if seq >= at:
                del self.script[at]
                self.results.append((seq, cmd.value, run.remote(cmd, seq=seq, t_ns=t_ns)))


def _lockstep_run(fault: str, *, script: dict[int, Command] | None = None, wait_for_start: bool = False,
                  arm_ticks: int = 0, limit_s: float | None = None):  # type: ignore[no-untyped-def]
    """A driver Run of the cosine run in lockstep with one injected fault and a scripted operator."""
    from puncture_rt.run.driver import Run
    from puncture_rt.run.clocks.lockstep import LockstepClock

    events: list[tuple[str, dict[str, object]]] = []
    sink = BlockSink(lambda b: None, lambda t, s, k, d: events.append((k, d)))
    cfg = resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false", f"faults=[{fault}]"])
    body = build_body(cfg, sink, controller=ControllerName("artdic"))
    if limit_s is not None:
        body.seqn.limit_ns = round(limit_s * 1e9)
    op = _Operator(script or {})
    run = Run(body, LockstepClock(100_000, max_ticks=100_000), arm_ticks=arm_ticks, wait_for_start=wait_for_start,
              commands=op)
    body.rig.open()
    try:
        run.execute(signals=False)
    finally:
        body.rig.close()
    return run, op, events


def test_wait_for_start_stays_armed_and_up_in_fault_for_a_remote_recover() -> None:
    # the fault hits while the operator has the rig running; the scenario is 0.3 s
    run, op, events = _lockstep_run('{kind="position_nan", at_s=0.1, duration_s=0.0001}', wait_for_start=True,
                                    script={640: Command.START, 1280: Command.START, 1920: Command.RECOVER,
                                            2560: Command.START}, limit_s=0.3)
    assert op.results == [(640, "start", True), (1280, "start", False), (1920, "recover", True),
                          (2560, "start", True)]
    transitions = [(d["from"], d["to"], d.get("reason")) for k, d in events if k == "transition"]
    assert transitions == [("configured", "armed", None), ("armed", "running", "remote"),
                           ("fault", "armed", "remote"), ("armed", "running", "remote"),
                           ("running", "stopping", "scenario complete"), ("stopping", "finished", "scenario complete")]
    s = run.summary(controller=ControllerName("artdic"), scenario="cosine", rig="sim", samples_recorded=0)
    assert s.final_state == "finished" and s.remote_commands == 3 and s.fault is None


def test_without_wait_for_start_a_fault_ends_the_run_once_the_output_is_safe() -> None:
    run, _, _ = _lockstep_run('{kind="position_nan", at_s=0.1, duration_s=0.0001}', arm_ticks=10)
    assert run.body.state is State.FAULT and run.body.output_safe
    assert run.ticks == 1001  # ticks 0..1000: the fault at 0.1 s ends the run at once


def test_wait_for_start_a_remote_stop_ends_a_latched_fault() -> None:
    run, op, _ = _lockstep_run('{kind="read_error", at_s=0.05, duration_s=0.0001}', wait_for_start=True,
                               script={1024: Command.START, 2048: Command.STOP})
    # the fault hit while armed; start is refused while latched; stop ends the run at once, output safe
    assert op.results == [(1024, "start", False), (2048, "stop", True)]
    assert run.body.state is State.FAULT and run.body.output_safe and run.ticks == 2049
    assert run.stop_reason == "remote stop"


def test_one_command_set_with_its_wire_codes() -> None:
    # core.lifecycle.Command is the only spelling: the ring's codes and the Zenoh keys read it
    from puncture_rt.core.lifecycle import REMOTE_COMMANDS, command_from_code
    from puncture_rt.service import ring as R
    from puncture_rt.telemetry.keys import COMMANDS

    codes = [c.code for c in REMOTE_COMMANDS]
    assert len(set(codes)) == len(codes) and 0 not in codes
    assert all(command_from_code(c.code) is c for c in REMOTE_COMMANDS)
    assert command_from_code(0) is None and command_from_code(99) is None
    assert Command.FINISH.code == 0 and Command.TRIP.code == 0 and not Command.TRIP.remote
    assert COMMANDS == tuple(c.value for c in REMOTE_COMMANDS)
    assert (R.CMD_STOP, R.CMD_ARM, R.CMD_START, R.CMD_RECOVER) == (
        Command.STOP.code, Command.ARM.code, Command.START.code, Command.RECOVER.code)

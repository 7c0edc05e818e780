"""The lifecycle: allowed transitions, out-of-order commands, latched fault, events, stop ramp."""

from __future__ import annotations

import pytest

from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.errors import LifecycleError
from puncture_rt.loop.lifecycle import Command, Lifecycle, State
from puncture_rt.loop.sinks import BlockSink
from puncture_rt.loop.wiring import build_body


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

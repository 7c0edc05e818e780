"""The simulated DAQ's noise drawn ahead in the loop's slack: the same stream, the same samples.

``SimDaq.idle`` draws the next noise block in pieces into a spare pair; ``SimDaq.refill``
draws whatever is missing at the block boundary and swaps the pairs. Whatever the split,
the noise stream (and so every sample) must be the one drawn block by block in one call
each, force then position, as every run so far: each test here compares against that.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from puncture_rt.core.compile import jit
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import resolve
from puncture_rt.config.rig import RigConfig
from puncture_rt.config.run import SUPERVISOR_OFF_OVERRIDES
from puncture_rt.hal.base import AIN_SIZE, DaqBackend
from puncture_rt.hal.sim.daq import NOISE_BLOCK, NOISE_I, NOISE_PIECE, SimDaq
from puncture_rt.hal.sim.noise import NoiseScheduler
from puncture_rt.tick.body import LoopBody
from puncture_rt.run.clocks.lockstep import simulate

PERIOD_NS = 100_000
SEED = 11
QUIET = ["telemetry.enabled=false", *SUPERVISOR_OFF_OVERRIDES]


def _reference_blocks(daq: SimDaq, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The first ``n`` noise blocks as every run so far drew them: one call per block and channel."""
    rng = np.random.default_rng(daq.seed)
    out = []
    for _ in range(n):
        f = rng.standard_normal(NOISE_BLOCK) * daq.noise._nf
        x = rng.standard_normal(NOISE_BLOCK) * daq.noise._nx
        out.append((f, x))
    return out


def test_generator_gives_the_same_values_in_pieces_as_in_one_call() -> None:
    """The property the design rests on (numpy's Generator keeps no state between calls)."""
    whole = np.random.default_rng(5).standard_normal(3 * NOISE_BLOCK)
    rng = np.random.default_rng(5)
    pieces = np.empty_like(whole)
    i = 0
    for n in (1, 7, NOISE_PIECE, 1000, 2 * NOISE_BLOCK, 3):
        rng.standard_normal(out=pieces[i:i + n])
        i += n
    rng.standard_normal(out=pieces[i:])
    assert np.array_equal(whole, pieces)


def _sim_daq() -> SimDaq:
    return SimDaq(RigConfig(), period_ns=PERIOD_NS, seed=SEED)


#: pieces drawn ahead before read i: none (all at the boundary), a few (partly drawn), all of it
PATTERNS = {
    "synchronous": lambda i: 0,
    "partial": lambda i: 1 if i % 700 == 0 else 0,
    "ahead": lambda i: 2 * NOISE_BLOCK // NOISE_PIECE,
    "irregular": lambda i: (i * 7919) % 5 if i % 3 == 0 else 0,
}


@pytest.mark.parametrize("pattern", list(PATTERNS))
def test_noise_drawn_ahead_is_the_stream_drawn_in_one_call(pattern: str) -> None:
    """Blocks drawn in any split equal the reference, and every read equals a synchronous DAQ's."""
    plan = PATTERNS[pattern]
    d, ref = _sim_daq(), _sim_daq()
    n_blocks = 4
    expect = _reference_blocks(d, n_blocks + 1)
    seen = [(np.array(d.noise.noise_f), np.array(d.noise.noise_x))]
    a, b = jit.zeros(AIN_SIZE), jit.zeros(AIN_SIZE)
    for i in range(n_blocks * NOISE_BLOCK):
        for _ in range(plan(i)):
            d.noise._draw(d.noise._next_f, d.noise._next_x, NOISE_PIECE)
        if d.state[NOISE_I] >= NOISE_BLOCK:
            d.noise.refill()
            seen.append((np.array(d.noise.noise_f), np.array(d.noise.noise_x)))
        d.write(0.3 * math.sin(i * 1e-3))
        ref.write(0.3 * math.sin(i * 1e-3))
        d.read_buf((i + 1) * PERIOD_NS, a)
        ref.read_buf((i + 1) * PERIOD_NS, b)
        assert list(a) == list(b), i
    assert len(seen) == n_blocks
    for (f, x), (ef, ex) in zip(seen, expect):
        assert np.array_equal(f, ef) and np.array_equal(x, ex)
    assert d.noise.refills == n_blocks - 1
    if pattern in ("synchronous", "partial"):
        assert d.noise.refills_waited == n_blocks - 1  # each block was finished at its boundary
    elif pattern == "ahead":
        assert d.noise.refills_waited == 0


def test_interpreted_path_lists_get_the_same_stream() -> None:
    """The interpreted path's containers are lists: drawn in pieces into them, the same block."""
    d = _sim_daq()
    d.noise._next_f, d.noise._next_x = [0.0] * NOISE_BLOCK, [0.0] * NOISE_BLOCK
    for n in (NOISE_PIECE, 3 * NOISE_PIECE, 5, NOISE_BLOCK):
        d.noise._draw(d.noise._next_f, d.noise._next_x, n)
    d.state[NOISE_I] = NOISE_BLOCK
    d.noise.refill()
    assert isinstance(d.noise.noise_f, list)
    f, x = _reference_blocks(d, 2)[1]
    assert np.array_equal(np.array(d.noise.noise_f), f) and np.array_equal(np.array(d.noise.noise_x), x)


def test_refill_swaps_the_pairs_and_reset_keeps_the_current_one() -> None:
    d = _sim_daq()
    f0, x0, f1, x1 = d.noise.pairs
    d.state[NOISE_I] = NOISE_BLOCK
    d.noise.refill()
    assert d.noise.noise_f is f1 and d.noise.noise_x is x1 and d.noise.pairs[2] is f0 and d.state[NOISE_I] == 0.0
    d.reset()  # block 0 again, into the pair that is current (a body's tick table stays right)
    assert d.noise.noise_f is f1 and np.array_equal(d.noise.noise_f, _reference_blocks(d, 1)[0][0])
    assert d.noise.refills == 0


def test_idle_keeps_to_its_deadline_and_finishes_the_block(monkeypatch: pytest.MonkeyPatch) -> None:
    d = _sim_daq()
    d.idle(time.monotonic_ns())  # no time left: nothing is drawn
    assert d.noise._drawn == 0
    d.idle(time.monotonic_ns() + 10**10)  # ample time: the whole next block, then it returns
    assert d.noise._drawn == 2 * NOISE_BLOCK
    assert 0 < d.noise._piece_ns < 10**9
    reads: list[int] = []
    real_mono = time.monotonic_ns

    def counted() -> int:
        reads.append(1)
        return real_mono()

    until = real_mono() + 10**10
    monkeypatch.setattr(time, "monotonic_ns", counted)
    d.idle(until)  # nothing left to do: returns at once, without reading the clock or drawing
    monkeypatch.setattr(time, "monotonic_ns", real_mono)
    assert reads == [] and d.noise._drawn == 2 * NOISE_BLOCK
    d.state[NOISE_I] = NOISE_BLOCK
    d.noise.refill()
    assert d.noise.refills_waited == 0 and np.array_equal(d.noise.noise_x, _reference_blocks(d, 2)[1][1])


def test_other_backends_inherit_a_no_op_idle() -> None:
    assert SimDaq.idle is not DaqBackend.idle
    assert DaqBackend.idle(_sim_daq(), 0) is None


def _cfg(*extra: str):  # type: ignore[no-untyped-def]
    return resolve("configs/paper-cosine.toml", overrides=["telemetry.enabled=false", "seed=3", *extra])


@pytest.mark.parametrize("pattern", ["partial", "ahead", "idle", "slack"])
def test_lockstep_samples_are_bit_identical_with_noise_drawn_ahead(pattern: str,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """A lockstep run whose ticks draw noise ahead (tick by tick, in the compiled one-call tick or on
    the interpreted path) gives exactly the samples of the plain block run (refills drawn whole)."""
    cfg = _cfg()
    ref = simulate(cfg, controller=ControllerName("aretdic"), duration_s=1.3)
    tick = LoopBody.tick
    refills: list[int] = []
    switched = [0]

    def ticking(self: LoopBody, seq: int, t_ns: int, lateness_ns: int = 0, missed: int = 0):  # type: ignore[no-untyped-def]
        d = self._hw.backend
        assert isinstance(d, SimDaq)
        if pattern == "idle":
            d.idle(time.monotonic_ns() + 20_000)
        elif pattern == "slack":  # what the fixed-rate clock calls: the block switch, too, is made here
            self.idle(time.monotonic_ns() + 20_000)
        elif pattern == "ahead" or seq % 1500 == 0:
            d.noise._draw(d.noise._next_f, d.noise._next_x, NOISE_PIECE if pattern == "partial" else 2 * NOISE_BLOCK)
        n = d.noise.refills
        state = tick(self, seq, t_ns, lateness_ns, missed)
        if d.noise.refills != n:
            refills.append(d.noise.refills_waited)
        switched[0] = d.noise.refills
        return state

    monkeypatch.setattr(LoopBody, "tick", ticking)
    got = simulate(cfg, controller=ControllerName("aretdic"), duration_s=1.3, block=False)
    assert got.summary.final_state == ref.summary.final_state == "finished"
    assert switched[0] >= 3  # 13 000 running ticks: the blocks ran out three times
    if pattern == "slack":
        assert not refills  # every switch was made in the slack, none inside a tick
    if pattern == "ahead":
        assert refills[-1] == 0  # every block was ready at the boundary
    elif pattern == "partial":
        assert refills[-1] == len(refills)  # each was finished at the boundary
    assert got.samples.dtype == ref.samples.dtype and len(got.samples) == len(ref.samples)
    assert got.samples.tobytes() == ref.samples.tobytes()
    assert got.events == ref.events


def test_run_samples_replay_bit_identically(tmp_path: Path, tolerant_rig: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """`run` draws its noise ahead in the slack: replayed in lockstep on its own tick times
    (refills drawn whole at the boundary), every sample comes out the same, bit for bit."""
    from puncture_rt.service.realtime import run
    from puncture_rt.replay.resim import resimulate

    drawn: list[int] = []
    refill = NoiseScheduler.refill

    def counting(self: NoiseScheduler) -> None:
        drawn.append(self._drawn)
        refill(self)

    idle = NoiseScheduler.idle

    def roomy(self: NoiseScheduler, until_ns: int) -> None:
        # 0.2 ms more than the slack the loop saw: on a loaded host there may be no piece's worth of
        # slack in a whole run, and this test is about what drawing ahead does to the samples
        idle(self, until_ns + 200_000)

    monkeypatch.setattr(NoiseScheduler, "refill", counting)
    monkeypatch.setattr(NoiseScheduler, "idle", roomy)
    out = tmp_path / "run.mcap"
    # catch_up: every tick of the second runs (with skip, a loaded host skips most of them, and
    # then no noise block runs out: nothing to test)
    cfg = resolve("configs/paper-cosine.toml", rig_path=tolerant_rig, overrides=[*QUIET, "loop.overrun=catch_up"])
    s = run(cfg, controller=ControllerName("artdic"), duration_s=1.0, out_path=out, rt=False)
    assert s.final_state == "finished", s.fault
    assert s["timing"]["idle_calls"] > 0
    assert drawn and max(drawn) > 0  # the loop drew ahead in its slack before a block ran out
    monkeypatch.setattr(NoiseScheduler, "refill", refill)
    monkeypatch.setattr(NoiseScheduler, "idle", idle)
    res = resimulate(out)
    assert res.clock == "recorded ticks"
    n = min(len(res.samples), len(res.recorded))
    assert n > 0.9 * len(res.recorded) and n > NOISE_BLOCK + 100  # a refill inside
    assert res.samples[:n].tobytes() == res.recorded[:n].tobytes()


def test_fixed_rate_clock_calls_idle_in_the_slack_with_the_next_deadline() -> None:
    """After each tick with time left, idle(deadline) of the next tick; never when the deadline has passed."""
    from _fake_time import FakeTime

    from puncture_rt.config.run import OverrunPolicy
    from puncture_rt.run.clocks.fixed_rate import FixedRateClock

    calls: list[tuple[int, int]] = []
    starts: list[int] = []
    fake = FakeTime()

    def idle(until_ns: int) -> None:
        calls.append((fake.t_ns, until_ns))  # the time the clock read last, before it called

    clock = FixedRateClock(200_000, policy=OverrunPolicy.SKIP, busy_wait_ns=50_000, idle=idle, time_source=fake)

    def tick(seq: int, k: int, t_ns: int, late: int, missed: int) -> bool:
        starts.append(k)
        if seq == 20:
            fake.advance(2_000_000)  # a tick far past its period: the next deadline has gone, no idle before it
        return seq < 60

    clock.run(tick)
    period = clock.period_ns
    given = {until for _, until in calls}
    assert calls and all(now < until for now, until in calls)
    assert all((until - clock.t0_ns) % period == 0 for until in given)  # always a deadline of the grid
    assert clock.t0_ns + (starts[20] + 1) * period not in given  # passed during the slow tick: no idle for it
    st = clock.stats.summary()
    assert st["idle_calls"] == len(calls) == 60 and st["idle_late_calls"] == 0


def _latched_run(python_path: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[np.ndarray, list[tuple[object, ...]]]:
    """ARMED, RUNNING, a latched FAULT held for more than a noise block, RECOVER, ARMED, RUNNING again,
    ticked one by one (``run --wait-for-start`` does this on the fixed-rate clock)."""
    from puncture_rt.core.lifecycle import Command, State
    from puncture_rt.run.sinks import BlockSink
    from puncture_rt.blocks.fault import Fault
    from puncture_rt.tick.compose import build_body

    if python_path:
        place = LoopBody._place

        def no_arena(self: LoopBody) -> bool:
            place(self)
            return False

        monkeypatch.setattr(LoopBody, "_place", no_arena)
    blocks: list[np.ndarray] = []
    events: list[tuple[object, ...]] = []
    sink = BlockSink(blocks.append, lambda t, s, k, d: events.append((t, s, k, repr(d))))
    body = build_body(_cfg(), sink)
    assert body._fused is not python_path
    body.rig.open()
    body.activate()
    body.command(Command.ARM, t_ns=0, seq=0)
    for seq in range(2 * NOISE_BLOCK + 1500):
        t = seq * PERIOD_NS
        if seq in (100, NOISE_BLOCK + 900):
            body.command(Command.START, t_ns=t, seq=seq)
        elif seq == 600:
            body._trip(Fault("test", 1.0, 0.0, t, seq))
        elif seq == NOISE_BLOCK + 800:
            body.command(Command.RECOVER, t_ns=t, seq=seq)
        body.tick(seq, t)
    sink.flush()
    body.rig.close()
    assert body._fused is not python_path  # every phase entry kept the path
    monkeypatch.undo()
    samples = np.concatenate(blocks)
    assert {int(State.FAULT), int(State.ARMED), int(State.RUNNING)} <= set(samples["state"].tolist())
    return samples, events


@pytest.mark.skipif(not jit.ENABLED, reason="the compiled path is off")
def test_noise_block_switched_in_a_latched_fault_keeps_the_compiled_tick_right(monkeypatch: pytest.MonkeyPatch) -> None:
    """Latched FAULT ticks run the one-call compiled tick (the safe output, no checks) and equal the
    Python path's, sample for sample; and a noise block that runs out on either path leaves the
    tick table on the current pair, so after the recover the compiled ticks equal them too."""
    fast, fev = _latched_run(False, monkeypatch)
    slow, sev = _latched_run(True, monkeypatch)
    assert fast.tobytes() == slow.tobytes()
    assert fev == sev

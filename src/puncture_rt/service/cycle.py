"""One cycle of ``run`` on the real-time clock: its loop body, the fixed-rate clock, its timing report.

A cycle is built anew for each cycle of a session (a fresh controller, phases and
supervisor) on the rig, ring and I/O process every cycle shares (:class:`LoopEnv`).
No I/O happens in :func:`run_cycle` while the clock runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from puncture_rt.config.loading import LoadedConfig
from puncture_rt.config.run import OverrunPolicy
from puncture_rt.hal.rig import Rig
from puncture_rt.run.clocks.fixed_rate import (PART_NAMES, FixedRateClock, PartTimer, TimedRig, TimedSink,
                                               realtime_section, spin_ns)
from puncture_rt.run.clocks.rt_setup import RealtimeSetup, loop_steps
from puncture_rt.run.driver import Run, TickFn
from puncture_rt.run.summary import PartTiming, RealtimeReport, RtStep, TimingReport
from puncture_rt.service import ring as R
from puncture_rt.service.ring_commands import RingCommands
from puncture_rt.service.run_options import RunOptions
from puncture_rt.tick.compose import build_body


@dataclass(frozen=True)
class LoopEnv:
    """What every cycle's clock run shares: configuration, options, rig, ring, I/O process, policy, period."""

    cfg: LoadedConfig
    opts: RunOptions
    rig: Rig
    ring: R.SharedRing
    proc: Any
    policy: OverrunPolicy
    period_ns: int


class CycleParts:
    """A cycle's loop body with its part timing: built anew for each cycle of a session."""

    def __init__(self, body: Any, trig: TimedRig | None, timer: PartTimer) -> None:
        self.body = body
        self.trig = trig
        self.timer = timer

    @classmethod
    def build(cls, cfg: LoadedConfig, ring: R.SharedRing, rig: Rig, arena: Any, name: str,
              opts: RunOptions) -> "CycleParts":
        """The body of law ``name`` on ``rig`` writing to ``ring`` (timed as ``opts.timing`` asks)."""
        timer = PartTimer(PART_NAMES)
        trig = TimedRig(rig, timer) if opts.timing is True else None
        sink: Any = TimedSink(ring, timer) if opts.timing is True else ring
        body = build_body(cfg, sink, controller=name, rig=trig if trig is not None else rig,  # type: ignore[arg-type]
                          arena=arena)
        if opts.duration_s is not None:
            body.seqn.limit_ns = round(opts.duration_s * 1e9)
        return cls(body, trig, timer)


def run_ns(body: Any) -> int:
    """Planned running time: the ``--duration`` cap, else the phases' nominal total, ns."""
    limit = body.seqn.limit_ns
    return int(limit if limit is not None else body.seqn.nominal_ns)


class FixedRateDriverClock:
    """The fixed-rate clock as a driver :class:`~puncture_rt.run.driver.Clock`, with part timing."""

    name = "fixed_rate"

    def __init__(self, clock: FixedRateClock, trig: TimedRig | None, timer: PartTimer | None) -> None:
        self.clock = clock
        self.period_ns = clock.period_ns
        self.trig = trig
        self.timer = timer

    def stall(self, duration_ns: int) -> None:
        """Busy-wait ``duration_ns`` on the loop thread (a commanded stall)."""
        spin_ns(duration_ns)

    def run(self, tick: TickFn) -> None:
        """Tick until ``tick`` returns False (each tick timed as a whole when a timer is set)."""
        trig = self.trig
        timer = self.timer
        if timer is None:
            self.clock.run(tick)
            return
        pc = time.perf_counter_ns

        def timed(seq: int, k: int, t_ns: int, late: int, missed: int) -> bool:
            t = pc()
            if trig is not None:  # None: the tick is timed alone (timing="tick")
                trig.t_start = t
            keep = tick(seq, k, t_ns, late, missed)
            timer.add(4, pc() - t)
            return keep

        self.clock.run(timed)


def run_cycle(env: LoopEnv, parts: CycleParts, head0: int = 0) -> tuple[Run, RealtimeReport, RingCommands]:
    """Real-time part: set up, tick until finished/fault, undo. No I/O in here.

    ``head0`` is the ring's sample count before this cycle (its samples are those after).
    """
    loop = env.cfg.run.loop
    body, rig, period_ns, opts = parts.body, env.rig, env.period_ns, env.opts
    timer = parts.timer if opts.timing else None
    clock = FixedRateClock(period_ns, policy=env.policy, busy_wait_ns=loop.busy_wait_ns,
                           stats_capacity=min(1 << 22, run_ns(body) // period_ns + 200_000),
                           pace=rig.wait_sample if env.policy is OverrunPolicy.HARDWARE_PACED else None,
                           pace_missed=lambda: rig.backend.missed_clocks,  # hardware clocks missed -> periods
                           idle=body.idle)  # the slack's work: the HAL's idle hook, the sim's noise-block switch
    hdr = env.ring.hdr
    commands = RingCommands(env.ring, env.proc, clock)
    run_obj = Run(body, FixedRateDriverClock(clock, parts.trig, timer),
                  arm_ticks=max(1, round(opts.arm_s * 1e9 / period_ns)),
                  wait_for_start=opts.wait_for_start, commands=commands)
    setup = (RealtimeSetup(cpu=loop.cpu, priority=loop.priority, require=opts.require_rt,
                           steps=loop_steps(loop.scheduler)) if opts.rt else None)
    try:
        with realtime_section(clock, setup):
            run_obj.execute(signals=opts.install_signals)
    finally:
        hdr[R.STATE] = int(body.state)
        hdr[R.LAST_SEQ] = body.last_seq
        hdr[R.LOOP_DONE] = 1
    return run_obj, _report(env, body, clock, run_obj, commands, timer, setup, head0), commands


def _report(env: LoopEnv, body: Any, clock: FixedRateClock, run_obj: Run, commands: RingCommands,
            timer: PartTimer | None, setup: RealtimeSetup | None, head0: int) -> RealtimeReport:
    """The cycle's real-time report: timing, parts, real-time steps, samples emitted."""
    period_ns = env.period_ns
    n_run = run_ns(body) // period_ns
    stats = clock.stats
    timing = TimingReport.model_validate({
        **stats.summary(), "running_ticks": run_obj.running_ticks, "period_ns": period_ns,
        "busy_wait_ns": clock.busy_wait_ns, "max_consecutive_missed": stats.max_consecutive,
        "running_missed_periods": (stats.missed_in(run_obj.k_start, run_obj.k_start + n_run)
                                   if run_obj.k_start >= 0 else None)})
    return RealtimeReport(
        rate_hz=1e9 / period_ns, overrun=env.policy.value, duration_s=run_ns(body) * 1e-9, io_dead=commands.io_dead,
        timing=timing,
        parts=({k: PartTiming.model_validate(v) for k, v in timer.summary().items()} if timer is not None else None),
        rt_setup=[RtStep.model_validate(r) for r in setup.report] if setup is not None else [],
        samples_emitted=env.ring.written - head0)

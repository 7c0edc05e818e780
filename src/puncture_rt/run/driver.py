"""The run driver: one run object for every clock (lockstep ``simulate``, fixed-rate ``run``, replay).

A :class:`Run` owns what the clocks used to script each on its own:

* the lifecycle commands: ARM before the first tick; START automatically after the armed
  ticks, or only on a remote ``start`` with ``wait_for_start``; STOP on a signal, a stop
  request or a remote ``stop``; RECOVER on a remote ``recover``;
* the signals (SIGINT, SIGTERM: an orderly stop, see :func:`stop_signals`);
* the run metadata written to the recording (:func:`run_metadata`);
* the typed summary (:class:`~puncture_rt.run.summary.RunSummary`, :meth:`Run.summary`).

Only the clock differs. A clock is anything with the :class:`Clock` protocol: it calls
``tick(seq, k, t_ns, lateness_ns, missed)`` until that returns False, and it can be
told to stall (the ``late_tick`` fault): the fixed-rate clock spins, the lockstep clock
moves its simulated time on, so the following deadlines are missed in both.

Nothing here does I/O while the clock runs: remote commands come from a
:class:`CommandPort` polled every 64 ticks (the shared-memory control block in ``run``).
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType
from typing import Any, Protocol

from puncture_rt.config.loading import LoadedConfig
from puncture_rt.tick.body import LoopBody
from puncture_rt.tick.ports import RowSink
from puncture_rt.core.lifecycle import Command, State
from puncture_rt.run.summary import FaultReport, RunSummary

#: tick(seq, k, t_ns, lateness_ns, missed) -> keep going
TickFn = Callable[[int, int, int, int, int], bool]
#: block(seq, k, n) -> (ticks done, keep going); (0, True): not now, tick one by one
BlockFn = Callable[[int, int, int], tuple[int, bool]]

_POLL_MASK = 63
_RUNNING = State.RUNNING


class Clock(Protocol):
    """What drives a :class:`Run`.

    Attributes
    ----------
    name
        ``lockstep``, ``replay`` or ``fixed_rate`` (recorded in the metadata and summary).
    period_ns
        Δt, ns.
    """

    name: str
    period_ns: int

    def run(self, tick: TickFn) -> None:
        """Call ``tick(seq, k, t_ns, lateness_ns, missed)`` until it returns False."""
        ...

    def stall(self, duration_ns: int) -> None:
        """Hold the loop for ``duration_ns`` inside the current tick (the ``late_tick`` fault)."""
        ...


class BlockClock(Clock, Protocol):
    """A clock that can hand whole blocks of ticks to compiled code (the lockstep clock)."""

    def run_blocks(self, tick: TickFn, block: BlockFn | None) -> None:
        """As :meth:`Clock.run`, and whole blocks through ``block(seq, k, n)`` whenever it takes them."""
        ...


@dataclass(frozen=True, slots=True)
class Blocks:
    """Whole lockstep blocks for a :class:`Run`: the clock that offers them and the sink the kernel writes rows into.

    Attributes
    ----------
    clock
        The run's clock (the same object as ``Run.clock``).
    rows
        The body's sink (the same object as ``LoopBody.sink``).
    """

    clock: BlockClock
    rows: RowSink


class CommandPort(Protocol):
    """The loop's mailbox, polled every 64 ticks (``run``: the ring's control block)."""

    def poll(self, run: "Run", seq: int, t_ns: int, state: State) -> None:
        """Publish the state; hand stop requests and remote commands to ``run``."""
        ...


@contextmanager
def stop_signals(on_signal: Callable[[str], None],
                 signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[bool]:
    """Turn ``signals`` into ``on_signal(name)`` calls for the duration (main thread only).

    Yields whether the handlers were installed. The handlers only call ``on_signal``
    (which sets a flag); the previous handlers are restored on exit.
    """
    if threading.current_thread() is not threading.main_thread():
        yield False
        return

    def handler(sig: int, _frame: FrameType | None) -> None:
        on_signal(signal.Signals(sig).name)

    old = {s: signal.signal(s, handler) for s in signals}
    try:
        yield True
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_metadata(cfg: LoadedConfig, controller: str, clock: str,
                 **extra: object) -> tuple[dict[str, Any], dict[str, Any]]:
    """The resolved config (with the controller actually run) and the run's ``extra`` metadata.

    ``extra`` always has ``clock`` and ``version``; the caller adds the rest
    (``start_time_ns``, ``rate_hz``, ...).
    """
    from puncture_rt import __version__  # a metadata lookup: only a run that records needs it

    resolved = cfg.to_dict()
    resolved["run"]["controller"] = str(getattr(controller, "value", controller))
    return resolved, {"clock": clock, "version": __version__, **extra}


class Run:
    """One run of the loop body on a clock.

    Parameters
    ----------
    body
        The wired loop body (rig built; the run opens and closes it through its hooks).
    clock
        A :class:`Clock`.
    arm_ticks
        Ticks spent ARMED before the automatic START (0: start before the first tick).
    wait_for_start
        Stay ARMED until a remote ``start``; stay up in FAULT for a remote ``recover``.
        Only a stop (signal, stop request, remote ``stop``) ends such a run.
    commands
        Polled every 64 ticks (None: no mailbox).
    fault_hold_ticks
        After a fault (without ``wait_for_start``), keep ticking at most this many ticks
        until the safe write succeeds: a failed write must not leave the output live.
    blocks
        Let a clock that can (the lockstep clock) run whole blocks of ticks in compiled
        code (:meth:`tick_block`), rows straight into the sink's buffer; None ticks one
        by one (same kernels, same results).

    Attributes
    ----------
    stop_reason
        Why the run is stopping (None while it runs).
    interrupted
        A signal asked for the stop.
    """

    def __init__(self, body: LoopBody, clock: Clock, *, arm_ticks: int = 0, wait_for_start: bool = False,
                 commands: CommandPort | None = None, fault_hold_ticks: int = 10_000,
                 blocks: Blocks | None = None) -> None:
        self.body = body
        self.clock = clock
        self.arm_ticks = arm_ticks
        self.wait_for_start = wait_for_start
        self.commands = commands
        self.fault_hold_ticks = fault_hold_ticks
        self.blocks = blocks
        self.stop_reason: str | None = None
        self.interrupted = False
        self.remote_commands = 0
        self.running_ticks = 0
        self.gap_ticks = 0
        self.missed_periods = 0
        self.ticks = 0
        self.k_start = -1          # deadline index of the automatic start (-1: not yet, -2: remote)
        self.wall_s = 0.0
        self._stop_handled = False
        self._fault_ticks = 0
        self._plain = not body.faults.enabled  # no injected stall to apply (fixed for the run)

    # ------------------------------------------------------------------ requests (any thread / handler)
    def request_stop(self, reason: str) -> None:
        """Ask for an orderly stop (the first reason wins); acted on at the next tick."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def on_signal(self, name: str) -> None:
        """A signal handler's action: an orderly stop named after the signal."""
        if self.stop_reason is None:
            self.interrupted = True
        self.request_stop(name)

    def remote(self, cmd: Command, *, seq: int, t_ns: int) -> bool:
        """Apply a remote command if the lifecycle allows it now; return whether it was accepted.

        A ``stop`` in FAULT is accepted too: it ends a run that waits for a recover.
        """
        body = self.body
        if cmd is Command.STOP and body.state is State.FAULT:
            # nothing to ramp: the output is already held safe; the stop ends the latched run
            self.remote_commands += 1
            self.request_stop("remote stop")
            return True
        if not body.lifecycle.allowed(cmd):
            return False
        self.remote_commands += 1
        if cmd is Command.STOP:
            if self.stop_reason is None:
                self.stop_reason = "remote stop"
            self._stop_handled = True
        body.command(cmd, t_ns=t_ns, seq=seq, reason="remote")
        if cmd is Command.START:
            self.k_start = -2  # remote start: the running window is not known ahead
        return True

    # ------------------------------------------------------------------ the tick
    def tick(self, seq: int, k: int, t_ns: int, late: int, missed: int) -> bool:
        """One clock tick: the body, the fault stall, the mailbox, the automatic commands."""
        state = self.body.tick(seq, t_ns, late, missed)
        if state is _RUNNING and self._plain and not missed and self.stop_reason is None:
            # the common tick: of _after_tick only its two counters apply, and the mailbox poll
            self.ticks = seq + 1
            self.running_ticks += 1
            commands = self.commands
            if seq & _POLL_MASK or commands is None:
                return True
            commands.poll(self, seq, t_ns, state)
            if self.stop_reason is None and self.body.lifecycle.state is _RUNNING:
                return True
            return self._settle(seq, k, t_ns, self.body.state)
        return self._after_tick(seq, k, t_ns, missed, state)

    def tick_block(self, seq: int, k: int, n: int) -> tuple[int, bool]:
        """Up to ``n`` lockstep ticks from (seq, k) in one compiled block (:meth:`LoopBody.run_block`).

        Only while nothing needs the per-tick path: RUNNING on the simulated rig with no
        injected fault, no mailbox, no stop requested. Otherwise returns (0, True) and
        the clock ticks one by one. The last tick of a block goes through the same
        bookkeeping as :meth:`tick`.
        """
        body = self.body
        blocks = self.blocks
        if (n <= 0 or blocks is None or self.commands is not None or self.stop_reason is not None
                or not body.block_ready):
            return 0, True
        done = body.run_block(blocks.rows, seq, k, self.clock.period_ns, n)
        state = body.state
        self.running_ticks += done - 1
        last = seq + done - 1
        return done, self._after_tick(last, k + done - 1, (k + done - 1) * self.clock.period_ns, 0, state)

    def _after_tick(self, seq: int, k: int, t_ns: int, missed: int, state: State) -> bool:
        """Everything of a tick after the body: counters, the fault stall, the mailbox, the automatic commands."""
        body = self.body
        self.ticks = seq + 1
        self.missed_periods += missed
        if state is State.RUNNING:
            self.running_ticks += 1
            if missed:
                self.gap_ticks += 1
        faults = body.faults
        if faults.enabled:
            d = faults.extra_delay_ns(t_ns)
            if d:
                self.clock.stall(d)
        if self.commands is not None and seq & _POLL_MASK == 0:
            self.commands.poll(self, seq, t_ns, state)
            state = body.state
        return self._settle(seq, k, t_ns, state)

    def _settle(self, seq: int, k: int, t_ns: int, state: State) -> bool:
        """The end of a tick, after the mailbox: a requested stop, the automatic START, the end or the fault hold."""
        body = self.body
        if self.stop_reason is not None and not self._stop_handled:
            if state is State.RUNNING or state is State.ARMED:
                self._stop_handled = True
                body.command(Command.STOP, t_ns=t_ns, seq=seq, reason=self.stop_reason)
                state = body.state
            elif state is not State.STOPPING:
                self._stop_handled = True
        if state is State.ARMED and not self.wait_for_start and self.k_start == -1 \
                and self.stop_reason is None and k + 1 >= self.arm_ticks:
            self.k_start = k + 1
            body.command(Command.START, t_ns=(k + 1) * self.clock.period_ns, seq=seq)
            state = State.RUNNING
        if state is State.FINISHED:
            return False
        if state is State.FAULT:
            if self.wait_for_start and not self._stop_handled:
                return True  # latched, up for a remote recover
            self._fault_ticks += 1
            return not body.output_safe and self._fault_ticks < self.fault_hold_ticks
        return True

    # ------------------------------------------------------------------ the whole run
    def execute(self, *, signals: bool = True) -> None:
        """Activate the rig, arm, run the clock to the end, deactivate. Signals stop in order."""
        body = self.body
        wall0 = time.perf_counter()
        body.activate()
        try:
            body.command(Command.ARM, t_ns=0, seq=0)
            if self.arm_ticks <= 0 and not self.wait_for_start:
                self.k_start = 0
                body.command(Command.START, t_ns=0, seq=0)
            if signals:
                with stop_signals(self.on_signal):
                    self._run_clock()
            else:
                self._run_clock()
        finally:
            body.deactivate()
            self.wall_s = time.perf_counter() - wall0

    def _run_clock(self) -> None:
        blocks = self.blocks
        if blocks is not None:
            blocks.clock.run_blocks(self.tick, self.tick_block)
        else:
            self.clock.run(self.tick)

    def summary(self, *, controller: str, scenario: str, rig: str, samples_recorded: int,
                out: str | None = None) -> RunSummary:
        """The typed summary (no tracking metrics yet: see :meth:`RunSummary.with_metrics`)."""
        body = self.body
        st = body.state
        sim_s = (self.ticks + self.missed_periods) * self.clock.period_ns * 1e-9
        return RunSummary(
            controller=str(getattr(controller, "value", controller)), scenario=scenario, rig=rig, clock=self.clock.name,
            final_state=st.name.lower(),
            fault=FaultReport.model_validate(body.fault.to_dict()) if body.fault is not None else None,
            stop_reason=self.stop_reason or ("scenario complete" if st is State.FINISHED else None),
            interrupted=self.interrupted, samples_recorded=samples_recorded,
            limited_ticks=body.sup.limited_count, ticks=self.ticks, gap_ticks=self.gap_ticks,
            missed_periods=self.missed_periods, remote_commands=self.remote_commands,
            output_safe=body.output_safe, output_v=float(body.rig.applied_u_V), wall_s=self.wall_s,
            realtime_factor=sim_s / self.wall_s if self.wall_s > 0 else None, out=out)

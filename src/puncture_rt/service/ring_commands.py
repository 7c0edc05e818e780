"""The loop's side of the ring's control block: state, stop requests, the remote-command mailbox, I/O liveness."""

from __future__ import annotations

import select
import time
from typing import Any

from puncture_rt.core.lifecycle import Command, State, command_from_code
from puncture_rt.run.clocks.fixed_rate import FixedRateClock
from puncture_rt.run.driver import Run
from puncture_rt.service import ring as R
from puncture_rt.service.gains import apply_gain

_HEARTBEAT_STALE_NS = 3_000_000_000
#: the I/O process's exit and heartbeat are checked at every 16th poll (every 1024 ticks,
#: 0.1 s at 10 kHz): the check is a system call, costlier than the rest of a poll, and the
#: heartbeat's own threshold is 3 s; stop requests and commands are taken at every poll
_LIVENESS_MASK = 1023
# the control block's slots, bound once (the poll reads them at every 64th tick)
_H_STATE, _H_LAST_SEQ, _H_STOP_REQ = R.STATE, R.LAST_SEQ, R.STOP_REQ
_H_CMD_HEAD, _H_CMD_TAIL, _H_IO_HEARTBEAT_NS = R.CMD_HEAD, R.CMD_TAIL, R.IO_HEARTBEAT_NS


class RingCommands:
    """The loop's side of the ring's control block (a :class:`~puncture_rt.run.driver.CommandPort`).

    Publishes the state and last seq, takes the I/O process's stop requests and the
    remote-command mailbox (every poll), watches the I/O process (its exit, its
    heartbeat: every 1024 ticks); only header reads/writes, and a ``poll(2)`` of the
    process's sentinel. A poll with nothing pending is a few header accesses: it runs
    at 1.6 % of the ticks, often enough to set the tick's p99.
    """

    def __init__(self, ring: R.SharedRing, proc: Any, clock: FixedRateClock | None = None) -> None:
        self.ring = ring
        self.clock = clock
        self.hdr = ring.hdr
        self.proc = proc
        self.io_dead: str | None = None
        self.stop_taken = 0
        self.session_end = False
        sentinel = getattr(proc, "sentinel", None)
        self._exit_poll: Any = None
        if sentinel is not None:  # readable once the process has exited: cheaper than waitpid via exitcode
            self._exit_poll = select.poll()
            self._exit_poll.register(sentinel, select.POLLIN)

    def poll(self, run: Run, seq: int, t_ns: int, state: State) -> None:
        """Publish ``state`` and ``seq``; take a stop request and queued commands; watch the I/O process."""
        hdr = self.hdr
        hdr[_H_STATE] = state  # an IntEnum: an int
        hdr[_H_LAST_SEQ] = seq
        if seq == 0:
            self._publish_t0()
        if seq & _LIVENESS_MASK == 0 and self.io_dead is None:
            self._watch_io(run)
        if hdr[_H_STOP_REQ] and not self.stop_taken:  # stop first: no queued command can delay it
            self._take_stop(run, seq, t_ns)
        if hdr[_H_CMD_HEAD] > hdr[_H_CMD_TAIL]:  # the mailbox holds a command (SharedRing.next_command)
            self._drain(run, seq, t_ns)

    def _publish_t0(self) -> None:
        """The wall time of the clock's t0 (the samples' t_ns = 0), for the I/O process's log times.

        The clock sets t0 (monotonic) just before the first tick; the wall time is that
        instant on the system clock, so a sample's log time is its own wall time.
        """
        clock = self.clock
        if clock is not None and not self.hdr[R.T0_WALL_NS]:
            self.hdr[R.T0_WALL_NS] = clock.t0_ns + (time.time_ns() - time.monotonic_ns())

    def _watch_io(self, run: Run) -> None:
        """The I/O process has exited or its heartbeat is stale: stop the run, saying which."""
        ep = self._exit_poll
        exited = bool(ep.poll(0)) if ep is not None else self.proc.exitcode is not None
        if exited or time.monotonic_ns() - self.hdr[_H_IO_HEARTBEAT_NS] > _HEARTBEAT_STALE_NS:
            code = self.proc.exitcode
            self.io_dead = f"I/O process died (exit code {code})" if exited else "I/O process stopped responding"
            run.request_stop(self.io_dead)

    def _take_stop(self, run: Run, seq: int, t_ns: int) -> None:
        """The I/O process asks for a stop (its SIGTERM, a remote stop, a lost recording)."""
        hdr = self.hdr
        req = hdr[_H_STOP_REQ]
        self.stop_taken = req
        # a stop while no puncture runs (armed, waiting; or a latched fault) ends a session of
        # cycles; a stop of a running cycle ends that cycle only (run --wait-for-start)
        self.session_end = req != R.STOP_REMOTE or run.body.state in (State.ARMED, State.FAULT)
        if req == R.STOP_REMOTE:
            run.remote(Command.STOP, seq=seq, t_ns=t_ns)
        run.request_stop(R.STOP_REASONS.get(req, "stop requested"))
        hdr[_H_STATE] = int(run.body.state)
        hdr[R.STOP_ACK] = req

    def _drain(self, run: Run, seq: int, t_ns: int) -> None:
        """Take every queued remote command (the mailbox is bounded)."""
        hdr = self.hdr
        ring = self.ring
        cseq, code = ring.next_command()
        while cseq:
            cmd = command_from_code(code)
            if cmd is Command.SET:  # a live gain change, validated by the I/O process: lands between ticks
                ok = run.stop_reason is None and apply_gain(run.body.ctl, hdr[R.SET_PARAM], ring.hdr_f[R.SET_VALUE])
                if ok:
                    run.remote_commands += 1
                    hdr[R.SET_PARAM] = seq  # where it landed, for the I/O process's gain_change event
                    hdr[R.SET_VALUE] = t_ns
            else:
                ok = cmd is not None and run.stop_reason is None and run.remote(cmd, seq=seq, t_ns=t_ns)
            hdr[_H_STATE] = int(run.body.state)
            ring.ack_command(cseq, ok)
            cseq, code = ring.next_command()

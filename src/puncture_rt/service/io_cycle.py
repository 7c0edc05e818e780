"""One cycle of the I/O process (one run, one file): drain the ring, close the file with the summary, report.

Also the I/O process's side of the pipe to the loop process (:func:`send`,
:func:`wait_summary`) and what it does when the loop process is gone (:func:`lost_summary`).
"""

from __future__ import annotations

import errno as _errno
import os
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from puncture_rt.core.errors import PunctureError
from puncture_rt.core.lifecycle import state_name
from puncture_rt.run.summary import IoReport, IoTelemetry, RealtimeReport, RunSummary
from puncture_rt.service import ring as R
from puncture_rt.service.io_args import IoArgs
from puncture_rt.service.io_telemetry import TelemetryLink

_IDLE_S = 0.002
#: Longest wait for the loop's summary once the loop is done, s (the loop sends it at once).
SUMMARY_TIMEOUT_S = 30.0


def parent_gone(args: IoArgs) -> bool:
    return bool(args.parent_pid) and os.getppid() != args.parent_pid


def send(conn: Connection, msg: dict[str, Any]) -> bool:
    """Send to the loop process; False (quietly) when it is gone."""
    try:
        conn.send(msg)
    except OSError:  # BrokenPipeError, ConnectionResetError: the loop process died
        return False
    return True


def wait_summary(args: IoArgs, conn: Connection, hdr: memoryview) -> tuple[RunSummary, NextCycle | None] | None:
    """The loop's summary and the cycle that follows (None: the last), or None if the loop
    process dies, aborts or stays silent (bounded)."""
    deadline = time.monotonic() + SUMMARY_TIMEOUT_S
    while time.monotonic() < deadline:
        hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
        try:
            if conn.poll(0.1):
                msg = conn.recv()
                got = msg.get("summary")
                if not isinstance(got, RunSummary):
                    return None
                nxt = msg.get("next")
                return got, (NextCycle(index=int(nxt["index"]), out_path=nxt["out_path"]) if nxt else None)
        except (EOFError, OSError):
            return None
        if parent_gone(args):
            return None
    return None


def lost_summary(args: IoArgs, hdr: memoryview) -> RunSummary:
    """The summary of a run whose loop process vanished: what the I/O process itself knows."""
    run = args.config.get("run") or {}
    rig = args.config.get("rig") or {}
    rate = args.run_extra.get("rate_hz")
    return RunSummary(controller=str(run.get("controller", "")), scenario=str((run.get("scenario") or {}).get("name", "")),
                      rig=str(rig.get("name", "")), clock="fixed_rate", final_state=state_name(int(hdr[R.STATE])),
                      stop_reason="loop process lost",
                      realtime=RealtimeReport(rate_hz=float(rate) if rate else 0.0,
                                              overrun=str(args.run_extra.get("overrun", "")), loop_lost=True))


def write_error(exc: BaseException) -> tuple[int, str]:
    """(errno or -1, one-line reason) of a failed recorder write."""
    cause: BaseException | None = exc
    while cause is not None and not (isinstance(cause, OSError) and cause.errno):
        cause = cause.__cause__
    if isinstance(cause, OSError) and cause.errno:
        return cause.errno, f"{os.strerror(cause.errno)} ({_errno.errorcode.get(cause.errno, cause.errno)})"
    return -1, str(exc)


def count_kept(path: str | None) -> int | None:
    """Samples a recording on disk holds (read as ``replay`` reads it), or None if unreadable."""
    if path is None or not os.path.exists(path):
        return None
    from puncture_rt.recording.reader import read_recording

    try:
        return len(read_recording(path).samples)
    except (PunctureError, OSError, ValueError):
        return None


def open_recorder(args: IoArgs, path: str | None) -> Any:
    """The cycle's recorder (None: not recording); metadata "run" follows once t0 is known."""
    if path is None:
        return None
    from puncture_rt.recording.writer import McapRecorder

    return McapRecorder(path, t0_ns=args.t0_wall_ns, compression=args.compression,
                        chunk_size=args.chunk_size, zstd_level=args.zstd_level)


@dataclass(frozen=True)
class NextCycle:
    """The cycle that follows (``run --wait-for-start``): its index and file."""

    index: int
    out_path: str | None


@dataclass(frozen=True)
class IoShared:
    """What every cycle of the I/O process shares: its arguments, the ring, the telemetry and its report."""

    args: IoArgs
    ring: R.SharedRing
    telem: TelemetryLink | None
    #: the telemetry's state for the summary (``enabled``, ``ok``, ``error``, ``endpoints``): updated in place
    telem_report: dict[str, Any]


class IoCycle:
    """One cycle of a session (one run, one file): drain until the loop is done, close, report."""

    def __init__(self, shared: IoShared, recorder: Any, out_path: str | None, *, index: int,
                 heads: tuple[int, int] = (0, 0)) -> None:
        from puncture_rt.analysis.metrics import MetricsAccumulator

        self.args = shared.args
        self.ring = shared.ring
        self.hdr = shared.ring.hdr
        self.out_path = out_path
        self.recorder = recorder
        self.telem = shared.telem
        self.telem_report = shared.telem_report
        self.index = index
        self.head0, self.drops0 = heads  # the ring's counters when the cycle began
        self.metrics_acc = MetricsAccumulator()  # constant memory, any run length
        self.written = 0
        self.n_events = 0
        self.gaps = 0
        self.last_seq = -1
        self.loop_lost = False
        self.telem_errors = 0
        self.rec_error: str | None = None
        self.opened = False  # the recorder of a later cycle is opened once its path is free to take
        self.boundary = (0, 0)  # the ring's (head, drops) when this cycle handed back its summary

    def lose_recording(self, exc: BaseException) -> None:
        """A full disk or an I/O error: keep what is on disk, ask the loop to stop, go on draining."""
        hdr = self.hdr
        code, self.rec_error = write_error(exc)
        hdr[R.IO_ERROR] = code
        if not hdr[R.STOP_REQ]:
            hdr[R.STOP_REQ] = R.STOP_IO_ERROR
        bad = self.recorder
        self.recorder = None
        if bad is not None:
            bad.abort()

    def start(self, t0_ns: int) -> None:
        """The samples' t_ns = 0 on the wall clock: every log time from here is the sample's own."""
        args = self.args
        if self.recorder is None and self.out_path is not None and not self.opened:
            try:
                self.recorder = open_recorder(args, self.out_path)
            except OSError as exc:
                self.lose_recording(exc)
        self.opened = True
        extra = {**args.run_extra, "start_time_ns": t0_ns, "cycle": self.index}
        if self.recorder is not None:
            try:
                self.recorder.start_at(t0_ns)
                self.recorder.write_run_metadata(args.config, args.phase_names, extra)
            except OSError as exc:
                self.lose_recording(exc)
        if self.telem is not None:
            try:
                self.telem.started(t0_ns)
            except Exception:  # noqa: BLE001 - telemetry is best effort
                pass

    def serve(self, conn: Connection) -> NextCycle | None:
        """Drain, finish the file with the summary, send it back; the next cycle, or None."""
        self._drain()
        got = None if self.loop_lost else wait_summary(self.args, conn, self.hdr)
        if got is None:
            self.loop_lost = True
            summary = lost_summary(self.args, self.hdr)
            nxt = None
        else:
            summary, nxt = got
        final = self._finish(summary, last=nxt is None)
        # where the next cycle's samples begin: the loop writes none until it has this reply, so
        # read the counters now, not after the send (a loaded host ran the next cycle's first
        # ticks in between, and that cycle then counted them as not its own: "incomplete")
        self.boundary = (int(self.hdr[R.S_HEAD]), int(self.hdr[R.S_DROPS]))
        send(conn, {"ok": True, "summary": final})
        if nxt is None:
            return None
        # the loop clears LOOP_DONE (after t0 and the stop slots) once it has this summary
        deadline = time.monotonic() + SUMMARY_TIMEOUT_S
        while self.hdr[R.LOOP_DONE] and time.monotonic() < deadline and not parent_gone(self.args):
            self.hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
            time.sleep(_IDLE_S)
        return nxt if not self.hdr[R.LOOP_DONE] else None

    def _drain(self) -> None:
        args = self.args
        ring = self.ring
        hdr = self.hdr
        telem = self.telem
        t0_wall = 0
        while True:
            hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
            done = hdr[R.LOOP_DONE] == 1
            if not t0_wall:
                t0_wall = int(hdr[R.T0_WALL_NS])
                if not t0_wall and not done and not parent_gone(args):
                    time.sleep(_IDLE_S)  # the first tick publishes t0: nothing is written before it
                    continue
                t0_wall = t0_wall or args.t0_wall_ns  # the loop ended (or died) before its first poll
                self.start(t0_wall)
            block = ring.read_samples()
            n = len(block)
            if n:
                self._samples(block)
            events = ring.read_events()
            for ev in events:
                self._event(ev)
            if telem is not None:
                self._telemetry(block if n else None, events)
            if done and ring.pending() == 0 and hdr[R.E_HEAD] == hdr[R.E_TAIL]:
                break
            if parent_gone(args):
                # the loop process died: what it published is in the ring; take it all, then close
                self.loop_lost = True
                if ring.pending() == 0 and hdr[R.E_HEAD] == hdr[R.E_TAIL]:
                    break
                continue
            if n < 256 and not events:
                time.sleep(_IDLE_S)

    def _samples(self, block: np.ndarray) -> None:
        n = len(block)
        seqs = block["seq"]
        first = int(seqs[0])
        if self.last_seq >= 0 and first != self.last_seq + 1:
            self.gaps += 1
        self.last_seq = int(seqs[-1])
        if self.last_seq - first != n - 1:  # the loop emits seq in order: a block without gaps spans n - 1
            self.gaps += int(np.count_nonzero(np.diff(seqs.astype(np.int64)) != 1))
        if self.recorder is not None:
            try:
                self.recorder.write_samples(block, self.args.phase_names)
            except OSError as exc:  # RecordingError is an OSError
                self.lose_recording(exc)
        self.metrics_acc.add(block)
        self.written += n

    def _telemetry(self, block: np.ndarray | None, events: list[dict[str, Any]]) -> None:
        telem = self.telem
        assert telem is not None
        try:
            if block is not None:
                telem.samples(block)
            for ev in events:
                telem.event(ev)
            telem.tick(self.written)
        except Exception as exc:  # noqa: BLE001 - telemetry is best effort
            self.telem_errors += 1
            self.telem_report["error"] = f"{type(exc).__name__}: {exc}"
        while telem.records:  # a live gain change: recorded like the loop's own events
            self._event(telem.records.pop(0))

    def _event(self, ev: dict[str, Any]) -> None:
        """Record one event (the loop's, or one the I/O process adds) and count it."""
        if self.recorder is not None:
            try:
                self.recorder.write_event(ev["t_ns"], ev["seq"], ev["kind"], ev["detail"])
            except OSError as exc:
                self.lose_recording(exc)
        self.n_events += 1

    def _finish(self, got: RunSummary, *, last: bool) -> RunSummary:
        """The cycle's summary completed (metrics, the I/O report) and the file closed with it."""
        hdr = self.hdr
        telem = self.telem
        io_report = IoReport(samples_written=self.written, events_written=self.n_events, seq_gaps=self.gaps,
                             telemetry=IoTelemetry.model_validate({
                                 **self.telem_report, "errors": self.telem_errors,
                                 "stats": dict(telem.pub.stats) if telem else None}))
        if telem is not None and last:
            try:
                telem.finish()
            except Exception:  # noqa: BLE001 - telemetry is best effort
                self.telem_errors += 1
            telem.close()  # before the file's close, as the loop process waits only so long for the end
        final = got.with_metrics(self.metrics_acc.result(self.args.phase_names)) if self.written else got
        final = final.with_realtime(
            io=io_report, loop_lost=self.loop_lost,
            recording_complete=(not self.loop_lost and self.rec_error is None and self.gaps == 0
                                and hdr[R.S_DROPS] == self.drops0 and self.written == hdr[R.S_HEAD] - self.head0
                                and self.out_path is not None))
        hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
        if self.recorder is not None:
            try:
                self.recorder.close(final.to_dict())
            except OSError as exc:  # the disk filled while writing the last chunk or the summary
                self.lose_recording(exc)
        if self.rec_error is not None:
            final = final.with_realtime(recording_complete=False, recording_error=self.rec_error,
                                        samples_kept=count_kept(self.out_path))
        hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
        return final

"""The I/O process of ``run``: drains the shared-memory ring into MCAP and Zenoh.

It is started (``multiprocessing``, spawn) before the loop process goes real-time. It:

1. attaches to the ring, opens the :class:`~puncture_rt.recording.writer.McapRecorder`
   and writes metadata ``"run"``; reports ready (or the error) on its pipe;
2. opens the Zenoh telemetry if enabled (best effort: a failure is reported and the
   recording goes on), with a :class:`~puncture_rt.telemetry.commands.CommandListener`
   that forwards valid remote commands to the loop: ``stop`` through the ring's
   ``STOP_REQ`` slot (first, always), the others through the bounded mailbox;
3. drains samples and events until the loop sets ``LOOP_DONE`` and the ring is empty,
   writing every sample, publishing batches, events and a status at ``status_hz``;
4. waits (bounded) for the loop's typed summary, adds the tracking metrics and its own
   report (:meth:`~puncture_rt.run.summary.RunSummary.with_metrics`, ``with_realtime``),
   closes the file with it as metadata ``"summary"`` and sends it back.

The log time of every record is ``t0 + t_ns`` with t0 the wall time of the clock's start,
which the loop publishes at its first tick (ring slot ``T0_WALL_NS``): nothing is written
before it, so a sample's log time is the wall time it was taken.

Faults and how this process reacts (docs/reliability.md lists them all):

* SIGINT is ignored (the loop process stops the run; this process finishes draining);
  SIGTERM asks the loop to stop (``STOP_REQ``) and keeps draining.
* A write error (ENOSPC, EIO, ...): the recording is abandoned where it stands (the
  chunks already written stay readable), ``IO_ERROR`` and ``STOP_REQ`` ask the loop to
  stop, draining goes on (samples are counted, not written) and the summary says
  ``recording_error`` and how many samples the file kept.
* The loop process disappears (``kill -9``): the ring is drained to the last sample
  the loop published, the file is closed (summary ``loop_lost``), the shared-memory
  block is unlinked, and the process exits 0 without a traceback.
"""

from __future__ import annotations

import errno as _errno
import os
import signal
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from types import FrameType
from typing import Any

import numpy as np

from puncture_rt.config.run import ZSTD_LEVEL_DEFAULT, RunConfig
from puncture_rt.core.errors import PunctureError
from puncture_rt.service import ring as R
from puncture_rt.core.lifecycle import Command, state_name
from puncture_rt.run.summary import IoReport, IoTelemetry, RealtimeReport, RunSummary

_IDLE_S = 0.002
#: Longest wait for the loop's summary once the loop is done, s (the loop sends it at once).
SUMMARY_TIMEOUT_S = 30.0


@dataclass
class IoArgs:
    """Everything the I/O process needs (picklable).

    Attributes
    ----------
    spec
        The ring to attach to.
    out_path
        MCAP file; None: do not record.
    t0_wall_ns
        Wall-clock run start, ns since the epoch.
    compression, chunk_size, zstd_level
        Recorder settings.
    config
        The resolved configuration (metadata ``"run"``).
    phase_names
        Names indexed by the samples' ``phase``.
    run_extra
        More metadata ``"run"`` entries.
    telemetry
        None: off. Else ``rig_name``, ``batch_ms``, ``status_hz``, ``commands_enabled``,
        ``zenoh_config`` (path or None), ``zenoh_overrides`` (dict or None).
    cpus
        CPUs to run on (None: leave as is).
    parent_pid
        The loop process.
    """

    spec: R.RingSpec
    out_path: str | None
    t0_wall_ns: int
    compression: str
    chunk_size: int
    config: dict[str, Any]
    phase_names: list[str]
    run_extra: dict[str, Any] = field(default_factory=dict)
    zstd_level: int = ZSTD_LEVEL_DEFAULT
    telemetry: dict[str, Any] | None = None
    cpus: set[int] | None = None
    parent_pid: int = 0


def _iso(t_ns: int) -> str:
    from datetime import datetime, timezone

    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).isoformat()


class _Telemetry:
    """Publisher, command listener and status pacing; every call is best effort."""

    def __init__(self, cfg: dict[str, Any], ring: R.SharedRing, phase_names: list[str], *,
                 config: dict[str, Any], start_time_ns: int, rate_hz: float | None = None) -> None:
        from puncture_rt.telemetry.commands import CommandListener
        from puncture_rt.telemetry.publisher import TelemetryPublisher, software_info
        from puncture_rt.telemetry.session import open_service
        from puncture_rt.telemetry.status import LiveStatus

        self.session, self.endpoints = open_service(cfg.get("zenoh_config"), overrides=cfg.get("zenoh_overrides"))
        self.pub = TelemetryPublisher(self.session, cfg["rig_name"], batch_ms=cfg["batch_ms"],
                                      endpoints=self.endpoints)
        self.listener = CommandListener(self.session, cfg["rig_name"], enabled=cfg["commands_enabled"],
                                        publish_event=self.pub.publish_event)
        self._ring = ring
        self._names = phase_names
        self._software = software_info()
        self._config = config
        self.started(start_time_ns)
        self._status_dt = 1.0 / cfg["status_hz"]
        self._next_status = 0.0
        self._waiting: dict[int, Any] = {}
        self.status = LiveStatus(phase_names, controller=(config.get("run") or {}).get("controller"), rate_hz=rate_hz)
        self._urgent = False
        self._stops: list[Any] = []
        self._closed = False
        self._changes: dict[int, Any] = {}   # mailbox seq -> the GainChange it carries
        self._live: dict[str, float] = {}    # gains changed live so far (their current values)
        self._run_cfg: RunConfig | None = None
        self.records: list[dict[str, Any]] = []  # events the I/O process itself adds to the recording

    def started(self, start_time_ns: int) -> None:
        """The info reply: the resolved run + rig, the software version and the start time (wall clock, ns)."""
        self.pub.set_info({"source": "run", "software": self._software, "phase_names": self._names,
                           "clock": "fixed_rate", "config": self._config, "start_wall_s": start_time_ns / 1e9,
                           "start_time_ns": start_time_ns, "start_time_iso": _iso(start_time_ns)})

    def samples(self, block: np.ndarray) -> None:
        self.status.add(block)
        self.pub.publish_samples(block, self._names)

    def event(self, ev: dict[str, Any]) -> None:
        self.pub.publish_event(ev)
        if self.status.event(ev):  # a fault or transition: status now, not at the next 10 Hz slot
            self._urgent = True
            self._next_status = 0.0

    def _publish_status(self, *, final: bool = False) -> None:
        hdr = self._ring.hdr
        state = None if self._urgent and not final else int(hdr[R.STATE])
        self._urgent = False
        self.pub.publish_status(self.status.build(state=state, drops_ring=int(hdr[R.S_DROPS]), final=final,
                                                  telemetry_put_errors=self.pub.stats["put_errors"]))

    def finish(self) -> None:
        """The terminal status (``final: true``), after the last sample was drained."""
        self.pub.flush()
        self._publish_status(final=True)

    def tick(self, written: int) -> None:
        hdr = self._ring.hdr
        self.pub.poll()
        now = time.monotonic()
        if now >= self._next_status:
            self._next_status = now + self._status_dt
            self._publish_status()
        self._commands()

    def _commands(self) -> None:
        """Forward remote commands: every pending stop first, then the mailbox (bounded)."""
        hdr = self._ring.hdr
        for cmd in self.listener.take_stops():
            if not hdr[R.STOP_REQ]:
                hdr[R.STOP_REQ] = R.STOP_REMOTE
            self._stops.append(cmd)
        if self._stops and hdr[R.STOP_ACK]:
            state = state_name(hdr[R.STATE])
            for cmd in self._stops:
                self.listener.accept(cmd, state=state)
            self._stops.clear()
        for seq in list(self._waiting):
            res = self._ring.command_result(seq)
            if res is None:
                continue
            cmd = self._waiting.pop(seq)
            state = state_name(hdr[R.STATE])
            change = self._changes.pop(seq, None)
            if change is not None:
                self._gain_done(cmd, change, res, state)
                continue
            if res:
                self.listener.accept(cmd, state=state)
            else:
                from puncture_rt.core.errors import LifecycleError

                self.listener.refuse(cmd, str(LifecycleError(command=cmd.name, state=str(state))), state=state)
        while len(self._waiting) < R.MAILBOX_SLOTS:
            nxt = self.listener.get(0)
            if nxt is None:
                break
            if nxt.name == "stop":  # arrived after take_stops(): same path
                if not hdr[R.STOP_REQ]:
                    hdr[R.STOP_REQ] = R.STOP_REMOTE
                self._stops.append(nxt)
                continue
            if nxt.name == Command.SET.value:
                self._set(nxt)
                continue
            posted = self._ring.post_command(Command(nxt.name).code)
            if posted is None:  # the loop has not drained the mailbox: refuse rather than queue without end
                self.listener.refuse(nxt, "command mailbox full", state=state_name(hdr[R.STATE]))
                break
            self._waiting[posted] = nxt

    def _set(self, cmd: Any) -> None:
        """A live gain change: validated here by the config schema, applied by the loop between ticks."""
        from puncture_rt.service.gains import plan_gain_change

        state = state_name(self._ring.hdr[R.STATE])
        if self._changes:  # one at a time: the value travels in the ring's two SET slots
            self.listener.refuse(cmd, "a gain change is still being applied", state=state)
            return
        try:
            change = plan_gain_change(self._run_config(), str(self._config["run"]["controller"]),
                                      cmd.assignment or "", current=self._live)
        except PunctureError as exc:
            self.listener.refuse(cmd, str(exc), state=state)
            return
        except Exception as exc:  # noqa: BLE001 - an answer, never a lost command
            self.listener.refuse(cmd, f"cannot check the change: {type(exc).__name__}: {exc}", state=state)
            return
        posted = self._ring.post_set(change.slot, change.new)
        if posted is None:
            self.listener.refuse(cmd, "command mailbox full", state=state)
            return
        self._waiting[posted] = cmd
        self._changes[posted] = change

    def _gain_done(self, cmd: Any, change: Any, applied: bool, state: str) -> None:
        """The loop's answer to a gain change: accepted and recorded (old, new), or refused with why."""
        if not applied:
            self.listener.refuse(cmd, f"{change.key} not applied: the run is stopping", state=state)
            return
        hdr = self._ring.hdr
        name = change.key.split(".", 1)[1]
        self._live[name] = change.new
        ev = {"t_ns": int(hdr[R.SET_VALUE]), "seq": int(hdr[R.SET_PARAM]), "kind": "gain_change",
              "detail": {"key": change.key, "old": change.old, "new": change.new, "from": cmd.sender,
                         "bumpless": name == "k3"}}
        self.records.append(ev)  # into the recording (the cycle writes it)
        self.event(ev)
        self.listener.accept(cmd, state=state)

    def _run_config(self) -> "RunConfig":

        if self._run_cfg is None:
            self._run_cfg = RunConfig.model_validate(self._config["run"])
        return self._run_cfg

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for closer in (self.listener.close, self.pub.close, self.session.close):
            try:
                closer()
            except Exception:  # noqa: BLE001 - shutting down a best-effort side channel
                pass


def _on_sigterm(ring: R.SharedRing) -> Any:
    def handler(_sig: int, _frame: FrameType | None) -> None:
        if not ring.hdr[R.STOP_REQ]:
            ring.hdr[R.STOP_REQ] = R.STOP_IO_SIGTERM
    return handler


def io_main(args: IoArgs, conn: Connection) -> None:
    """Entry point of the I/O process (see the module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if args.cpus:
        try:
            os.sched_setaffinity(0, args.cpus)
        except OSError:
            pass  # not pinned: still correct, only noisier
    ring = R.SharedRing.attach(args.spec)
    signal.signal(signal.SIGTERM, _on_sigterm(ring))
    try:
        _serve(args, ring, conn)
    except PunctureError as exc:  # process boundary: report to the loop process instead of a traceback
        _send(conn, {"ok": False, "error": str(exc)})
        raise SystemExit(2) from None
    finally:
        if _parent_gone(args):
            ring.unlink()  # nobody else will: the creator is dead
        ring.close()


def _parent_gone(args: IoArgs) -> bool:
    return bool(args.parent_pid) and os.getppid() != args.parent_pid


def _send(conn: Connection, msg: dict[str, Any]) -> bool:
    """Send to the loop process; False (quietly) when it is gone."""
    try:
        conn.send(msg)
    except OSError:  # BrokenPipeError, ConnectionResetError: the loop process died
        return False
    return True


def _wait_summary(args: IoArgs, conn: Connection, hdr: memoryview) -> tuple[RunSummary, _Next | None] | None:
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
                return got, (_Next(index=int(nxt["index"]), out_path=nxt["out_path"]) if nxt else None)
        except (EOFError, OSError):
            return None
        if _parent_gone(args):
            return None
    return None


def _lost_summary(args: IoArgs, hdr: memoryview) -> RunSummary:
    """The summary of a run whose loop process vanished: what the I/O process itself knows."""
    run = args.config.get("run") or {}
    rig = args.config.get("rig") or {}
    rate = args.run_extra.get("rate_hz")
    return RunSummary(controller=str(run.get("controller", "")), scenario=str((run.get("scenario") or {}).get("name", "")),
                      rig=str(rig.get("name", "")), clock="fixed_rate", final_state=state_name(int(hdr[R.STATE])),
                      stop_reason="loop process lost",
                      realtime=RealtimeReport(rate_hz=float(rate) if rate else 0.0,
                                              overrun=str(args.run_extra.get("overrun", "")), loop_lost=True))


def _write_error(exc: BaseException) -> tuple[int, str]:
    """(errno or -1, one-line reason) of a failed recorder write."""
    cause: BaseException | None = exc
    while cause is not None and not (isinstance(cause, OSError) and cause.errno):
        cause = cause.__cause__
    if isinstance(cause, OSError) and cause.errno:
        return cause.errno, f"{os.strerror(cause.errno)} ({_errno.errorcode.get(cause.errno, cause.errno)})"
    return -1, str(exc)


def max_samples_per_chunk(chunk_size_bytes: int) -> int:
    """Most samples one MCAP chunk of ``chunk_size_bytes`` holds: the loss bound of a killed I/O process.

    A sample message is at least its record header (31 bytes), the CDR header and the packed
    sample; the writer closes a chunk once it reaches ``chunk_size_bytes`` (minimum 1024).
    What the I/O process had taken from the ring but not yet written is at most one
    chunk in progress.
    """
    from puncture_rt.core.sample import SAMPLE_DTYPE
    from puncture_rt.recording.schema import CDR_HEADER

    return max(int(chunk_size_bytes), 1024) // (31 + len(CDR_HEADER) + SAMPLE_DTYPE.itemsize) + 1


def count_kept(path: str | None) -> int | None:
    """Samples a recording on disk holds (read as ``replay`` reads it), or None if unreadable."""
    if path is None or not os.path.exists(path):
        return None
    from puncture_rt.recording.reader import read_recording

    try:
        return len(read_recording(path).samples)
    except (PunctureError, OSError, ValueError):
        return None


def _open_recorder(args: IoArgs, path: str | None) -> Any:
    """The cycle's recorder (None: not recording); metadata "run" follows once t0 is known."""
    if path is None:
        return None
    from puncture_rt.recording.writer import McapRecorder

    return McapRecorder(path, t0_ns=args.t0_wall_ns, compression=args.compression,
                        chunk_size=args.chunk_size, zstd_level=args.zstd_level)


def _serve(args: IoArgs, ring: R.SharedRing, conn: Connection) -> None:
    """Open the outputs, report ready, then serve cycles until the loop says no more follow."""
    recorder = _open_recorder(args, args.out_path)
    telem: _Telemetry | None = None
    telem_report: dict[str, Any] = {"enabled": args.telemetry is not None, "ok": False, "error": None}
    if args.telemetry is not None:
        try:
            telem = _Telemetry(args.telemetry, ring, args.phase_names, config=args.config,
                               start_time_ns=args.t0_wall_ns, rate_hz=args.run_extra.get("rate_hz"))
            telem_report["ok"] = True
            telem_report["endpoints"] = telem.endpoints
        except Exception as exc:  # noqa: BLE001 - Zenoh failing must not stop the recording
            telem_report["error"] = f"{type(exc).__name__}: {exc}"
    ring.hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
    ring.hdr[R.IO_READY] = 1
    # if the loop process is already gone this returns False; the drain below finds it out
    _send(conn, {"ok": True, "telemetry": telem_report, "pid": os.getpid()})
    cycle = _Cycle(args, ring, recorder, args.out_path, telem, telem_report, index=1)
    try:
        while True:
            nxt = cycle.serve(conn)
            if nxt is None:
                break
            cycle = _Cycle(args, ring, None, nxt.out_path, telem, telem_report, index=nxt.index,
                           heads=(int(ring.hdr[R.S_HEAD]), int(ring.hdr[R.S_DROPS])))
    finally:
        if telem is not None:
            telem.close()


@dataclass(frozen=True)
class _Next:
    """The cycle that follows (``run --wait-for-start``): its index and file."""

    index: int
    out_path: str | None


class _Cycle:
    """One cycle of a session (one run, one file): drain until the loop is done, close, report."""

    def __init__(self, args: IoArgs, ring: R.SharedRing, recorder: Any, out_path: str | None,
                 telem: _Telemetry | None, telem_report: dict[str, Any], *, index: int,
                 heads: tuple[int, int] = (0, 0)) -> None:
        from puncture_rt.analysis.metrics import MetricsAccumulator

        self.args = args
        self.ring = ring
        self.hdr = ring.hdr
        self.out_path = out_path
        self.recorder = recorder
        self.telem = telem
        self.telem_report = telem_report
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

    def lose_recording(self, exc: BaseException) -> None:
        """A full disk or an I/O error: keep what is on disk, ask the loop to stop, go on draining."""
        hdr = self.hdr
        code, self.rec_error = _write_error(exc)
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
                self.recorder = _open_recorder(args, self.out_path)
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

    def serve(self, conn: Connection) -> _Next | None:
        """Drain, finish the file with the summary, send it back; the next cycle, or None."""
        self._drain()
        got = None if self.loop_lost else _wait_summary(self.args, conn, self.hdr)
        if got is None:
            self.loop_lost = True
            summary = _lost_summary(self.args, self.hdr)
            nxt = None
        else:
            summary, nxt = got
        final = self._finish(summary, last=nxt is None)
        _send(conn, {"ok": True, "summary": final})
        if nxt is None:
            return None
        # the loop clears LOOP_DONE (after t0 and the stop slots) once it has this summary
        deadline = time.monotonic() + SUMMARY_TIMEOUT_S
        while self.hdr[R.LOOP_DONE] and time.monotonic() < deadline and not _parent_gone(self.args):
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
                if not t0_wall and not done and not _parent_gone(args):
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
                if self.recorder is not None:
                    try:
                        self.recorder.write_event(ev["t_ns"], ev["seq"], ev["kind"], ev["detail"])
                    except OSError as exc:
                        self.lose_recording(exc)
                self.n_events += 1
            if telem is not None:
                self._telemetry(block if n else None, events)
            if done and ring.pending() == 0 and hdr[R.E_HEAD] == hdr[R.E_TAIL]:
                break
            if _parent_gone(args):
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
            ev = telem.records.pop(0)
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

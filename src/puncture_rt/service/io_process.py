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
4. waits (bounded) for the loop's summary, adds the tracking metrics and its own counters,
   closes the file with metadata ``"summary"`` and sends the merged summary back.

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

from puncture_rt.config.run import ZSTD_LEVEL_DEFAULT
from puncture_rt.core.errors import PunctureError
from puncture_rt.service import ring as R
from puncture_rt.core.lifecycle import state_name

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
        # the resolved run + rig, the software version and the start time (wall clock, ns)
        self.pub.set_info({"source": "run", "software": software_info(), "phase_names": phase_names,
                           "clock": "fixed_rate", "config": config, "start_wall_s": start_time_ns / 1e9,
                           "start_time_ns": start_time_ns, "start_time_iso": _iso(start_time_ns)})
        self._ring = ring
        self._names = phase_names
        self._status_dt = 1.0 / cfg["status_hz"]
        self._next_status = 0.0
        self._waiting: dict[int, Any] = {}
        self.status = LiveStatus(phase_names, controller=(config.get("run") or {}).get("controller"), rate_hz=rate_hz)
        self._urgent = False
        self._stops: list[Any] = []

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
            posted = self._ring.post_command(R.CMD_NAMES[nxt.name])
            if posted is None:  # the loop has not drained the mailbox: refuse rather than queue without end
                self.listener.refuse(nxt, "command mailbox full", state=state_name(hdr[R.STATE]))
                break
            self._waiting[posted] = nxt

    def close(self) -> None:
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


def _wait_summary(args: IoArgs, conn: Connection, hdr: memoryview) -> dict[str, Any] | None:
    """The loop's summary, or None if the loop process dies or stays silent (bounded)."""
    deadline = time.monotonic() + SUMMARY_TIMEOUT_S
    while time.monotonic() < deadline:
        hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
        try:
            if conn.poll(0.1):
                msg = conn.recv()
                return dict(msg.get("summary") or {})
        except (EOFError, OSError):
            return None
        if _parent_gone(args):
            return None
    return None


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


def _serve(args: IoArgs, ring: R.SharedRing, conn: Connection) -> None:
    recorder = None
    if args.out_path is not None:
        from puncture_rt.recording.writer import McapRecorder

        recorder = McapRecorder(args.out_path, t0_ns=args.t0_wall_ns, compression=args.compression,
                                chunk_size=args.chunk_size, zstd_level=args.zstd_level)
        recorder.write_run_metadata(args.config, args.phase_names, args.run_extra)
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

    from puncture_rt.analysis.metrics import MetricsAccumulator

    metrics_acc = MetricsAccumulator()  # constant memory, any run length
    written = 0
    n_events = 0
    gaps = 0
    last_seq = -1
    loop_lost = False
    telem_errors = 0
    rec_error: str | None = None
    hdr = ring.hdr

    def lose_recording(exc: BaseException) -> None:
        # a full disk or an I/O error: keep what is on disk, ask the loop to stop, go on draining
        nonlocal recorder, rec_error
        code, rec_error = _write_error(exc)
        hdr[R.IO_ERROR] = code
        if not hdr[R.STOP_REQ]:
            hdr[R.STOP_REQ] = R.STOP_IO_ERROR
        bad = recorder
        recorder = None
        if bad is not None:
            bad.abort()

    while True:
        hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
        done = hdr[R.LOOP_DONE] == 1
        block = ring.read_samples()
        n = len(block)
        if n:
            seqs = block["seq"]
            first = int(seqs[0])
            if last_seq >= 0 and first != last_seq + 1:
                gaps += 1
            last_seq = int(seqs[-1])
            if last_seq - first != n - 1:  # the loop emits seq in order: a block without gaps spans n - 1
                gaps += int(np.count_nonzero(np.diff(seqs.astype(np.int64)) != 1))
            if recorder is not None:
                try:
                    recorder.write_samples(block, args.phase_names)
                except OSError as exc:  # RecordingError is an OSError
                    lose_recording(exc)
            metrics_acc.add(block)
            written += n
        events = ring.read_events()
        for ev in events:
            if recorder is not None:
                try:
                    recorder.write_event(ev["t_ns"], ev["seq"], ev["kind"], ev["detail"])
                except OSError as exc:
                    lose_recording(exc)
            n_events += 1
        if telem is not None:
            try:
                if n:
                    telem.samples(block)
                for ev in events:
                    telem.event(ev)
                telem.tick(written)
            except Exception as exc:  # noqa: BLE001 - telemetry is best effort
                telem_errors += 1
                telem_report["error"] = f"{type(exc).__name__}: {exc}"
        if done and ring.pending() == 0 and hdr[R.E_HEAD] == hdr[R.E_TAIL]:
            break
        if _parent_gone(args):
            # the loop process died: what it published is in the ring; take it all, then close
            loop_lost = True
            if ring.pending() == 0 and hdr[R.E_HEAD] == hdr[R.E_TAIL]:
                break
            continue
        if n < 256 and not events:
            time.sleep(_IDLE_S)

    summary: dict[str, Any] = {}
    got = None if loop_lost else _wait_summary(args, conn, hdr)
    if got is None:
        loop_lost = True
        summary["loop_lost"] = True
    else:
        summary = got
    io_stats = {"samples_written": written, "events_written": n_events, "seq_gaps": gaps,
                "telemetry": {**telem_report, "errors": telem_errors,
                              "stats": dict(telem.pub.stats) if telem else None}}
    metrics = metrics_acc.result(args.phase_names) if written else {}
    if telem is not None:
        try:
            telem.finish()
        except Exception:  # noqa: BLE001 - telemetry is best effort
            telem_errors += 1
        telem.close()
    final = {**metrics, **summary, "io": io_stats,
             "recording_complete": (not loop_lost and rec_error is None and gaps == 0 and hdr[R.S_DROPS] == 0
                                    and written == hdr[R.S_HEAD] and args.out_path is not None)}
    hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
    if recorder is not None:
        try:
            recorder.close(final)
        except OSError as exc:  # the disk filled while writing the last chunk or the summary
            lose_recording(exc)
    if rec_error is not None:
        final["recording_complete"] = False
        final["recording_error"] = rec_error
        final["samples_kept"] = count_kept(args.out_path)
    hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
    _send(conn, {"ok": True, "summary": final})

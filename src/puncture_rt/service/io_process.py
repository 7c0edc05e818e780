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

import os
import signal
import time
from multiprocessing.connection import Connection
from types import FrameType
from typing import Any

from puncture_rt.core.errors import PunctureError
from puncture_rt.service import ring as R
from puncture_rt.service.io_args import IoArgs
from puncture_rt.service.io_cycle import (SUMMARY_TIMEOUT_S, IoCycle, IoShared, count_kept, open_recorder, parent_gone,
                                          send)
from puncture_rt.service.io_telemetry import TelemetryLink

__all__ = ["SUMMARY_TIMEOUT_S", "IoArgs", "count_kept", "io_main", "max_samples_per_chunk"]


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
        send(conn, {"ok": False, "error": str(exc)})
        raise SystemExit(2) from None
    finally:
        if parent_gone(args):
            ring.unlink()  # nobody else will: the creator is dead
        ring.close()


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


def _serve(args: IoArgs, ring: R.SharedRing, conn: Connection) -> None:
    """Open the outputs, report ready, then serve cycles until the loop says no more follow."""
    recorder = open_recorder(args, args.out_path)
    telem: TelemetryLink | None = None
    telem_report: dict[str, Any] = {"enabled": args.telemetry is not None, "ok": False, "error": None}
    if args.telemetry is not None:
        try:
            telem = TelemetryLink(args.telemetry, ring, args.phase_names, config=args.config,
                               start_time_ns=args.t0_wall_ns, rate_hz=args.run_extra.get("rate_hz"))
            telem_report["ok"] = True
            telem_report["endpoints"] = telem.endpoints
        except Exception as exc:  # noqa: BLE001 - Zenoh failing must not stop the recording
            telem_report["error"] = f"{type(exc).__name__}: {exc}"
    ring.hdr[R.IO_HEARTBEAT_NS] = time.monotonic_ns()
    ring.hdr[R.IO_READY] = 1
    # if the loop process is already gone this returns False; the drain below finds it out
    send(conn, {"ok": True, "telemetry": telem_report, "pid": os.getpid()})
    shared = IoShared(args=args, ring=ring, telem=telem, telem_report=telem_report)
    cycle = IoCycle(shared, recorder, args.out_path, index=1)
    try:
        while True:
            nxt = cycle.serve(conn)
            if nxt is None:
                break
            cycle = IoCycle(shared, None, nxt.out_path, index=nxt.index, heads=cycle.boundary)
    finally:
        if telem is not None:
            telem.close()

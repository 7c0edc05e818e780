"""The loop process's link to the I/O process: start it, wait until it is ready, hand it the summary, end it.

Every wait here is bounded: a dead, stopped or hung I/O process never holds the loop
process (docs/reliability.md).
"""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

from puncture_rt.core.errors import RecordingError
from puncture_rt.run.summary import RingCounters, RunSummary
from puncture_rt.service import ring as R
from puncture_rt.service.io_process import IoArgs, io_main

_FINISH_STALE_NS = 15_000_000_000  # the I/O process beats while waiting and closing; 15 s: it is stopped


def start_io(args: IoArgs, start_method: str) -> tuple[Any, Any]:
    """Start the I/O process (``start_method``: a multiprocessing one); returns it and the loop's pipe end."""
    ctx: Any = mp.get_context(start_method)
    conn, child = ctx.Pipe()
    proc = ctx.Process(target=io_main, args=(args, child), name="puncture-rt-io", daemon=True)
    proc.start()
    child.close()
    return proc, conn


def end_io(proc: Any, wait_s: float = 5.0) -> None:
    """Let the I/O process exit, else end it: every wait is bounded (a SIGSTOPped child ignores SIGTERM)."""
    proc.join(timeout=wait_s)
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout=1.0)
    if proc.is_alive():
        proc.kill()  # SIGKILL also ends a stopped process; multiprocessing's exit hook would wait forever
        proc.join(timeout=1.0)


def check_zenoh(zenoh_config: str | None, overrides: dict[str, Any] | None, *, commands: bool) -> None:
    """The Zenoh config loads; remote commands also need access control and authentication (ConfigError)."""
    from puncture_rt.telemetry.session import check_command_config, load_config

    zcfg = load_config(zenoh_config, overrides=overrides, role="service")
    if commands:
        check_command_config(zcfg, source=zenoh_config or "<zenoh defaults>")


def wait_ready(conn: Any, proc: Any, path: Path | None) -> dict[str, Any]:
    """The I/O process's ready message (its telemetry report), else RecordingError saying why not."""
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        try:
            msg: dict[str, Any] | None = conn.recv() if conn.poll(0.05) else None
        except (EOFError, OSError):  # closed, or reset by a killed I/O process
            break
        if msg is not None:
            if not msg.get("ok"):
                raise RecordingError(path=path or "<none>", reason=f"I/O process failed: {msg.get('error')}")
            return msg
        if not proc.is_alive():
            break
    proc.join(timeout=1.0)
    raise RecordingError(path=path or "<none>", reason=f"I/O process did not start (exit code {proc.exitcode}); "
                                                       "a script calling run() needs an `if __name__ == '__main__':` guard")


def finish(summary: RunSummary, ring: R.SharedRing, proc: Any, conn: Any,
           next_cycle: dict[str, Any] | None = None) -> RunSummary:
    """Hand the typed summary to the I/O process; return the one it completed and wrote.

    The I/O process adds the tracking metrics and its own report
    (:meth:`RunSummary.with_metrics`, :meth:`RunSummary.with_realtime`); when it cannot,
    the summary comes back with ``recording_complete`` False and the reason.
    """
    summary = summary.with_realtime(ring=RingCounters.model_validate(ring.counters()))
    rt = summary.realtime
    assert rt is not None
    if rt.io_dead:
        return summary.with_realtime(recording_complete=False)
    try:
        conn.send({"summary": summary, "next": next_cycle})
    except OSError:
        return summary.with_realtime(recording_complete=False)
    io_error: str | None
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        try:
            msg = conn.recv() if conn.poll(0.1) else None
        except (EOFError, OSError) as exc:  # closed, or reset by a killed I/O process
            io_error = ("I/O process closed its pipe before sending the summary"
                        + (f" ({exc.strerror or exc})" if isinstance(exc, OSError) else ""))
            break
        if msg is not None:
            if msg.get("ok"):
                final: RunSummary = msg["summary"]
                return final
            io_error = str(msg.get("error"))
            break
        if not proc.is_alive():
            io_error = f"I/O process exited (code {proc.exitcode}) before closing the file"
            break
        if time.monotonic_ns() - ring.hdr[R.IO_HEARTBEAT_NS] > _FINISH_STALE_NS:
            io_error = "I/O process stopped responding while closing the file"
            break
    else:
        io_error = "I/O process did not close the file in time"
    return summary.with_realtime(io_error=io_error, recording_complete=False)

"""An MCAP recorder fed from a writer thread: recording off the tick's thread (issue 23, item 4).

In lockstep the tick and the recorder shared one thread: a sample cost the tick (~0.4 µs)
plus its recording (~0.45 µs, most of it zstd). Here the tick's thread only copies each
block and hands it over; a writer thread lays the chunks out and compresses them. zstd
releases the GIL while it compresses, so it runs on the second core while the compiled
tick runs on the first.

Nothing is dropped: the hand-over queue is bounded, and a full queue makes the tick's
thread wait (lockstep has no deadline to miss). A write that fails in the writer thread
(a full disk) is raised in the caller at its next call or at :meth:`close`, and the file
is then aborted as :meth:`McapRecorder.abort` leaves it.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Mapping
from typing import Any

import numpy as np

from puncture_rt.recording.writer import McapRecorder

#: blocks queued at most before the caller waits (a lockstep block is up to 1 % of a run)
_PENDING = 16


class BackgroundRecorder:
    """The methods of :class:`McapRecorder` that a run calls, applied in order by a writer thread.

    Parameters
    ----------
    recorder
        The open recorder; only the writer thread touches it from now on.
    copy
        Copy each block handed over (the caller reuses its buffer); False when the caller
        hands over blocks it never touches again (a structured copy costs ~0.2 µs a sample).
    """

    def __init__(self, recorder: McapRecorder, *, copy: bool = True) -> None:
        self.recorder = recorder
        self._copy = copy
        self.path = recorder.path
        self._q: queue.Queue[tuple[str, tuple[Any, ...]]] = queue.Queue(maxsize=_PENDING)
        self._error: BaseException | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._work, name="puncture-rt-recorder", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        rec = self.recorder
        while True:
            op, args = self._q.get()
            if op == "stop":
                return
            if self._error is not None:
                continue  # drain: the caller is told at its next call
            try:
                if op == "samples":
                    rec.write_samples(*args)
                elif op == "event":
                    rec.write_event(*args)
                elif op == "metadata":
                    rec.write_run_metadata(*args)
            except BaseException as exc:  # noqa: BLE001 - handed to the caller, never lost
                self._error = exc

    def _put(self, op: str, *args: Any) -> None:
        if self._error is not None:
            self._fail()
        self._q.put((op, args))

    def _fail(self) -> None:
        err = self._error
        assert err is not None
        self.abort()
        raise err

    def write_samples(self, records: np.ndarray, phase_names: list[str]) -> None:
        """Queue ``records`` (a copy of them unless built with ``copy=False``)."""
        if len(records):
            self._put("samples", records.copy() if self._copy else records, list(phase_names))

    def write_event(self, t_ns: int, seq: int, kind: str, detail: Mapping[str, Any] | None = None) -> None:
        """Queue one event, after the samples queued before it."""
        self._put("event", t_ns, seq, kind, dict(detail) if detail is not None else None)

    def write_run_metadata(self, config: Mapping[str, Any], phase_names: list[str],
                           extra: Mapping[str, Any] | None = None) -> None:
        """Queue metadata ``"run"`` (see :meth:`McapRecorder.write_run_metadata`)."""
        self._put("metadata", config, list(phase_names), extra)

    def _join(self) -> None:
        if self._thread.is_alive():
            self._q.put(("stop", ()))
            self._thread.join()

    def close(self, summary: Mapping[str, Any] | None = None) -> None:
        """Wait for the writer, then close the file with ``summary``; a writer's error is raised here."""
        if self._closed:
            return
        self._join()
        if self._error is not None:
            self._fail()
        self._closed = True
        self.recorder.close(summary)

    def abort(self) -> None:
        """Stop the writer and close the file without a summary (never raises)."""
        self._closed = True
        self._join()
        self.recorder.abort()

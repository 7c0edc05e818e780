"""``replay publish FILE``: publish a recording on the same keys as a live rig.

Samples go out at their recorded pace divided by ``speed`` (batched like a live rig),
events at their recorded time, and a status message at ``status_hz`` built from the
replayed samples; the ``info`` queryable answers the recording's metadata.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from puncture_rt.core.errors import UsageError
from puncture_rt.core.sample import SAMPLE_DTYPE
from puncture_rt.telemetry.keys import RIG_NAME_RE
from puncture_rt.telemetry.publisher import TelemetryPublisher, software_info
from puncture_rt.telemetry.session import open_service
from puncture_rt.telemetry.status import LiveStatus
from puncture_rt.telemetry.status import state_name as state_name

#: Pacing step of the replay loop, s.
_STEP_S = 0.001


# why: the library's keyword API (replay_publish and tests call it so); the replay itself is _Replayer's
def publish_records(
    publisher: TelemetryPublisher,
    samples: np.ndarray,
    phase_names: Sequence[str],
    events: Sequence[dict[str, Any]] = (),
    *,
    speed: float = 1.0,
    loop: bool = False,
    max_loops: int | None = None,
    status_hz: float = 10.0,
    stop: threading.Event | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    controller: str | None = None,
    rate_hz: float | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Publish a block of records (and events) paced by their ``t_ns``.

    Parameters
    ----------
    publisher
        Where to publish.
    samples
        SAMPLE_DTYPE records in time order.
    phase_names
        Names indexed by ``samples["phase"]``.
    events
        Recorded events (``t_ns``, ``seq``, ``kind``, ``detail``), published at ``t_ns``.
    speed
        Replay speed factor (``inf``: as fast as possible; batches then fill to the size cap).
    loop
        Start over at the end (until ``stop`` is set or ``max_loops`` passes are done).
    max_loops
        Number of passes when ``loop`` is true (``None``: unlimited).
    status_hz
        Rate of the synthesized status messages.
    stop
        Set it to end the replay early.
    controller, rate_hz
        The recorded controller and loop rate, for the status (rate: missed deadlines).
    progress
        Called with (samples published in this pass, samples) as the replay goes.

    Returns
    -------
    dict
        JSON-ready summary: ``samples``, ``events``, ``passes``, ``wall_s``, ``stopped``.

    Raises
    ------
    UsageError
        If ``speed`` is not positive or the records are not SAMPLE_DTYPE.
    """
    if not speed > 0:
        raise UsageError(option="speed", value=speed, rule="must be > 0")
    if samples.dtype != SAMPLE_DTYPE:
        raise UsageError(option="samples", value=str(samples.dtype), rule="not SAMPLE_DTYPE records")
    tl = _Timeline.build(samples, phase_names, events, speed)
    live = LiveStatus(tl.names, controller=controller, rate_hz=rate_hz, source="replay")
    rp = _Replayer(publisher, tl, live, speed, 1.0 / status_hz,
                   _Hooks(stop=stop, clock=clock, sleep=sleep, progress=progress))
    out = rp.out
    start_wall = clock()
    stopped = False
    while not stopped:
        stopped = rp.one_pass()
        publisher.flush()
        last = not loop or (max_loops is not None and out["passes"] + 1 >= max_loops)
        if tl.n and not stopped:
            rp.status(final=last)
        out["passes"] += 1
        if last:
            break
    out["stopped"] = stopped
    out["wall_s"] = clock() - start_wall
    return out


@dataclass(frozen=True)
class _Timeline:
    """The records and the events on one axis: seconds of replay from the first record (``speed`` applied)."""

    samples: np.ndarray
    names: list[str]
    t: np.ndarray        # the samples' t_ns, int64
    rel: np.ndarray      # their replay time, s
    evs: list[dict[str, Any]]
    ev_t: np.ndarray     # the events' t_ns, int64
    ev_rel: np.ndarray   # their replay time, s
    fast: bool           # speed = inf: everything is due at once

    @property
    def n(self) -> int:
        """Samples."""
        return int(self.samples.shape[0])

    @classmethod
    def build(cls, samples: np.ndarray, phase_names: Sequence[str], events: Sequence[dict[str, Any]],
              speed: float) -> "_Timeline":
        """The timeline of ``samples`` and ``events`` (sorted by ``t_ns``) at ``speed``."""
        evs = sorted(events, key=lambda e: int(e.get("t_ns", 0)))
        ev_t = np.asarray([int(e.get("t_ns", 0)) for e in evs], dtype=np.int64)
        n = int(samples.shape[0])
        t = samples["t_ns"].astype(np.int64) if n else np.zeros(0, np.int64)
        t0 = int(t[0]) if n else (int(ev_t[0]) if len(ev_t) else 0)
        fast = not np.isfinite(speed)
        rel = (t - t0).astype(np.float64) / 1e9 / speed if not fast else np.zeros(n)
        ev_rel = (ev_t - t0).astype(np.float64) / 1e9 / speed if not fast else np.zeros(len(ev_t))
        return cls(samples=samples, names=list(phase_names), t=t, rel=rel, evs=evs, ev_t=ev_t, ev_rel=ev_rel,
                   fast=fast)

    def due(self, now_s: float) -> tuple[int, int]:
        """Samples and events due by replay time ``now_s`` (counts from the start)."""
        if self.fast:
            return self.n, len(self.evs)
        return (int(np.searchsorted(self.rel, now_s, side="right")),
                int(np.searchsorted(self.ev_rel, now_s, side="right")))


@dataclass(frozen=True)
class _Hooks:
    """The replay's clock, sleep, stop flag and progress callback (tests inject a virtual clock)."""

    stop: threading.Event | None
    clock: Callable[[], float]
    sleep: Callable[[float], None]
    progress: Callable[[int, int], None] | None


class _Replayer:
    """One replay's passes over a :class:`_Timeline`: samples and events at their time, the status between."""

    def __init__(self, publisher: TelemetryPublisher, tl: _Timeline, live: LiveStatus, speed: float,
                 status_period_s: float, hooks: _Hooks) -> None:
        self.pub = publisher
        self.tl = tl
        self.live = live
        self.speed = speed
        self.status_period_s = status_period_s
        self.hooks = hooks
        self.out: dict[str, Any] = {"samples": 0, "events": 0, "passes": 0, "stopped": False}

    def status(self, final: bool = False) -> None:
        """A status message from the samples replayed so far."""
        self.pub.publish_status({**self.live.build(final=final),
                                 "replay": {"pass": self.out["passes"], "speed": self.speed}})

    def _samples(self, pos: int, end: int) -> int:
        """Publish samples ``pos`` up to ``end``; the new position."""
        block = self.tl.samples[pos:end]
        self.live.add(block)
        self.pub.publish_samples(block, self.tl.names)
        self.out["samples"] += end - pos
        return end

    def _event(self, epos: int, pos: int) -> int:
        """Publish event ``epos`` after the samples before it; the new sample position."""
        tl = self.tl
        ev_end = int(np.searchsorted(tl.t, tl.ev_t[epos], side="right"))
        if ev_end > pos:  # samples before the event go out first
            pos = self._samples(pos, ev_end)
        self.pub.flush()
        self.pub.publish_event({**tl.evs[epos], "replay": True})
        if self.live.event(tl.evs[epos]):
            self.status()
        self.out["events"] += 1
        return pos

    def one_pass(self) -> bool:
        """Replay everything once, paced; True when stopped early."""
        tl, h = self.tl, self.hooks
        clock = h.clock
        n, n_ev = tl.n, len(tl.evs)
        pass_start = clock()
        pos = 0
        epos = 0
        next_status = pass_start
        self.live.reset()
        while pos < n or epos < n_ev:
            if h.stop is not None and h.stop.is_set():
                return True
            due, due_ev = tl.due(clock() - pass_start)
            while epos < due_ev:
                pos = self._event(epos, pos)
                epos += 1
            if due > pos:
                pos = self._samples(pos, due)
            else:
                self.pub.poll()
            if pos > 0 and clock() >= next_status:
                self.status()
                next_status = clock() + self.status_period_s
            if h.progress is not None:
                h.progress(pos, n)
            if pos < n or epos < n_ev:
                h.sleep(_STEP_S)
        return False


def _recorded(metadata: dict[str, dict[str, Any]], key: str) -> str | None:
    """A run-config entry of the recording (``config.run.<key>``), or None."""
    cfg = (metadata.get("run") or {}).get("config")
    run = cfg.get("run", cfg) if isinstance(cfg, dict) else None
    val = run.get(key) if isinstance(run, dict) else None
    return str(val) if val is not None else None


def _recorded_rate(metadata: dict[str, dict[str, Any]], samples: np.ndarray) -> float | None:
    """The loop rate, Hz: metadata ``run.rate_hz`` (``run``), else the median sample step."""
    rate = (metadata.get("run") or {}).get("rate_hz")
    if isinstance(rate, int | float) and rate > 0:
        return float(rate)
    if samples.shape[0] < 2:
        return None
    d = np.diff((samples["t_ns"].astype(np.int64) - samples["lateness_ns"].astype(np.int64)))
    step = float(np.median(d))
    return 1e9 / step if step > 0 else None


def rig_name_from_metadata(metadata: dict[str, dict[str, Any]], default: str = "replay") -> str:
    """The rig name the recorded run published under (``default`` if absent).

    That is the run's ``telemetry.rig_name`` when it set one, else the rig file's name
    (as ``run`` chooses), else an older recording's ``rig_name``/``rig`` entries.
    """
    config = (metadata.get("run") or {}).get("config")
    if isinstance(config, dict):
        tel = (config.get("run") or {}).get("telemetry") or {}
        for val in (tel.get("rig_name"), (config.get("rig") or {}).get("name")):
            if isinstance(val, str) and RIG_NAME_RE.match(val):
                return val
    for section in ("run", "rig", "summary"):
        meta = metadata.get(section) or {}
        for key in ("rig_name", "rig"):
            val = meta.get(key)
            if isinstance(val, dict):
                val = val.get("name")
            if isinstance(val, str) and RIG_NAME_RE.match(val):
                return val
    return default


# why: the library's keyword API (the CLI and tests call it so): one keyword per option of `replay publish`
def replay_publish(
    path: str | Path,
    *,
    speed: float = 1.0,
    loop: bool = False,
    rig_name: str | None = None,
    zenoh_config: str | Path | None = None,
    batch_ms: float = 10.0,
    max_loops: int | None = None,
    session: zenoh.Session | None = None,
    stop: threading.Event | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Publish a recording on ``puncture/<rig>/...`` (``replay publish FILE``).

    Parameters
    ----------
    path
        MCAP recording.
    speed, loop, max_loops, stop, progress
        See :func:`publish_records`.
    rig_name
        Rig name in the keys; default: the name the recorded run published under
        (:func:`rig_name_from_metadata`), else ``"replay"``.
    zenoh_config
        Zenoh JSON5 config file (ignored when ``session`` is given).
    batch_ms
        Sample batch period.
    session
        An open session to use (kept open); by default one is opened and closed here.

    Returns
    -------
    dict
        Summary from :func:`publish_records` plus ``file`` and ``rig``.
    """
    from puncture_rt.recording.reader import read_ours

    rec = read_ours(path)
    rig = rig_name or rig_name_from_metadata(rec.metadata)
    own = session is None
    endpoints: list[str] = []
    if session is None:
        sess, endpoints = open_service(zenoh_config)  # publishes as a rig: a service
    else:
        sess = session
    try:
        with TelemetryPublisher(sess, rig, batch_ms=batch_ms, endpoints=endpoints) as pub:
            pub.set_info({
                "source": "replay", "file": str(path), "speed": speed, "loop": loop,
                "truncated": bool(getattr(rec, "truncated", False)),
                "metadata": rec.metadata, "phase_names": list(rec.phase_names),
                "start_wall_s": time.time(), "software": software_info(),
            })
            summary = publish_records(pub, rec.samples, rec.phase_names, rec.events,
                                      speed=speed, loop=loop, max_loops=max_loops, stop=stop,
                                      controller=_recorded(rec.metadata, "controller"),
                                      rate_hz=_recorded_rate(rec.metadata, rec.samples), progress=progress)
    finally:
        if own:
            sess.close()
    return {"file": str(path), "rig": rig, **summary}

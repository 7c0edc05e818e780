"""``puncture-rt monitor``: live terminal view of a rig's telemetry (rich), or a JSON stream.

The CLI calls :func:`run_monitor` with plain arguments. The view shows force, position and
their references, running error, a small trace, loop timing, lifecycle state and recent
events; "no rig seen" until a rig publishes; telemetry gaps (seq jumps) as they happen.
"""

from __future__ import annotations

import errno
import json
import sys
import threading
from collections.abc import Callable
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import zenoh

from puncture_rt.telemetry.payloads import SampleBatch, records_to_dicts
from puncture_rt.telemetry.session import open_session
from puncture_rt.telemetry.subscriber import TelemetrySubscriber

_SPARK = "▁▂▃▄▅▆▇█"
#: A rig is called stale when nothing arrived for this long, s.
STALE_S = 1.0


def sparkline(values: np.ndarray, width: int, lo: float | None = None, hi: float | None = None) -> str:
    """Unicode sparkline of ``values`` resampled to ``width`` columns (NaN → space)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0 or width <= 0:
        return ""
    idx = np.linspace(0, v.size - 1, num=min(width, v.size)).astype(int)
    v = v[idx]
    finite = v[np.isfinite(v)]
    if finite.size == 0:
        return " " * v.size
    lo = float(finite.min()) if lo is None else lo
    hi = float(finite.max()) if hi is None else hi
    span = hi - lo if hi > lo else 1.0
    out = []
    for x in v:
        if not np.isfinite(x):
            out.append(" ")
        else:
            out.append(_SPARK[int(np.clip((x - lo) / span * (len(_SPARK) - 1), 0, len(_SPARK) - 1))])
    return "".join(out)


def _fmt(v: Any, spec: str = ".2f") -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return format(v, spec)
    return str(v)


def render(sub: TelemetrySubscriber, *, rig: str | None, width: int = 64) -> Any:
    """Build the rich renderable of one frame from the subscriber's state."""
    from rich.console import Group
    from rich.panel import Panel
    from rich.text import Text

    snap = sub.snapshot()
    if snap["rig"] is None:
        who = rig or "any rig"
        return Panel(Text(f"no rig seen (listening for {who} on puncture/{rig or '*'}/...)", style="yellow"),
                     title="puncture-rt monitor")
    trace = sub.trace()
    last = trace[-1] if trace is not None and trace.shape[0] else None
    parts: list[Any] = [_now_table(last), _status_table(sub.status or {})]
    if trace is not None and trace.shape[0] > 1:
        parts.append(_trace_text(trace, width))
    parts.append(_link_text(snap))
    events = sub.events()[-8:]
    if events:
        parts.append(_events_table(events))
    return Panel(Group(*parts), title=f"puncture-rt monitor — rig {snap['rig']}")


def _now_table(last: Any) -> Any:
    """The last sample: force, position and command, measured against the reference."""
    from rich.table import Table

    now = Table.grid(padding=(0, 2))
    now.add_column(style="bold")
    now.add_column(justify="right")
    now.add_column(justify="right")
    now.add_column(justify="right")
    now.add_row("", "measured", "reference", "error")
    if last is not None:
        now.add_row("force µN", _fmt(float(last["f_un"])), _fmt(float(last["f_ref_un"])),
                    _fmt(float(last["f_un"] - last["f_ref_un"])))
        now.add_row("position µm", _fmt(float(last["x_um"]), ".3f"), _fmt(float(last["x_ref_um"]), ".3f"),
                    _fmt(float(last["x_um"] - last["x_ref_um"]), ".3f"))
        now.add_row("command V", _fmt(float(last["u_v"]), ".3f"), "", "")
    return now


def _status_table(status: dict[str, Any]) -> Any:
    """The rig's last status: state, phase, running RMSE, loop and ring figures, drops, a fault."""
    from rich.table import Table
    from rich.text import Text

    st = Table.grid(padding=(0, 2))
    st.add_column(style="bold")
    st.add_column()
    state = str(status.get("state", "–"))
    st.add_row("state", Text(state, style="red bold" if state == "fault" else "green"))
    for key in ("phase", "controller", "seq", "t_s"):
        if key in status:
            st.add_row(key, _fmt(status[key]))
    for key, label, spec in (("rmse", "running RMSE", ".3f"), ("loop", "loop", ".1f"), ("ring", "ring", ".3f")):
        group = status.get(key) or {}
        if group:
            st.add_row(label, "  ".join(f"{k}={_fmt(v, spec)}" for k, v in group.items()))
    drops = status.get("drops")
    if drops:
        st.add_row("drops", json.dumps(drops))
    if status.get("fault"):
        st.add_row("fault", Text(json.dumps(status["fault"]), style="red"))
    if status.get("final"):
        st.add_row("run", Text("ended (terminal status)", style="bold"))
    return st


def _link_text(snap: dict[str, Any]) -> Any:
    """What reached this subscriber: samples, batches, gaps and losses, restarts, staleness."""
    from rich.text import Text

    tel = Text()
    age = snap["age_s"]
    tel.append(f"samples {snap['samples']}  batches {snap['batches']}  next seq {snap['next_seq']}  ")
    lost = snap["lost"] + snap["zenoh_missed"]
    tel.append(f"gaps {snap['gaps']} (lost {snap['lost']})", style="red bold" if lost else "")
    if snap["missed_start"]:  # joined after the rig's history window: the first seqs never came
        tel.append(f"  joined at seq {snap['missed_start']}", style="red")
    if snap["zenoh_missed"]:
        tel.append(f"  zenoh missed {snap['zenoh_missed']} puts", style="red")
    if snap["last_gap"]:
        tel.append(f"  last gap {snap['last_gap']['expected']}→{snap['last_gap']['got']}", style="red")
    if snap["restarts"]:
        tel.append(f"  restarts {snap['restarts']}", style="yellow")
    if age is not None and age > STALE_S:
        tel.append(f"  STALE: nothing for {age:.1f} s", style="yellow bold")
    return tel


def _trace_text(trace: np.ndarray, width: int) -> Any:
    """Sparklines of force against its reference (one scale) and of position."""
    from rich.text import Text

    f, fr = trace["f_un"], trace["f_ref_un"]
    both = np.concatenate([f, fr])
    both = both[np.isfinite(both)]
    lo, hi = (float(both.min()), float(both.max())) if both.size else (0.0, 1.0)
    return Text(f"force  {sparkline(f, width, lo, hi)}\nf_ref  {sparkline(fr, width, lo, hi)}\n"
                f"x      {sparkline(trace['x_um'], width)}  ({trace.shape[0]} samples)")


def _events_table(events: list[dict[str, Any]]) -> Any:
    """The last events, one line each."""
    from rich.table import Table

    ev = Table("event", "detail", box=None, show_header=True, header_style="bold")
    for e in events:
        detail = {k: v for k, v in e.items() if k not in ("kind", "rig", "wall_time_s", "event_seq")}
        ev.add_row(str(e.get("kind", "?")), json.dumps(detail)[:100])
    return ev


#: What ``echo`` can print (the kinds TelemetrySubscriber hands on).
TOPICS = ("samples", "status", "event")


def _json_printer(out: TextIO, lock: threading.Lock, full_samples: bool, closed: threading.Event,
                  topics: tuple[str, ...] = TOPICS) -> Any:
    state: dict[str, int | None] = {"next": None}

    def on_message(kind: str, rig: str, payload: Any) -> None:
        if kind not in topics:
            return
        if kind == "samples":
            assert isinstance(payload, SampleBatch)
            nxt = state["next"]
            line: dict[str, Any] = {
                "type": "samples", "rig": rig, "first_seq": payload.first_seq, "count": payload.count,
                "lost_before": (payload.first_seq - nxt) if nxt is not None and payload.first_seq > nxt else 0,
            }
            state["next"] = payload.first_seq + payload.count
            recs = records_to_dicts(payload.records if full_samples else payload.records[-1:],
                                    payload.phase_names)
            line["records" if full_samples else "last"] = recs if full_samples else recs[0]
        else:
            line = {"type": kind, "rig": rig, **payload}
        text = json.dumps(line, allow_nan=False, default=str)
        with lock:
            if closed.is_set():
                return
            try:
                out.write(text + "\n")
                out.flush()
            except BrokenPipeError:  # the reader went away (`monitor --json | head`): end the monitor
                closed.set()

    return on_message


# why: the library's keyword API (`monitor`, `echo` and tests call it so): one keyword per option;
# over 80 lines with the docstring that documents each (the body is ~30)
def run_monitor(
    rig: str | None = None,
    zenoh_config: str | Path | None = None,
    *,
    json_output: bool = False,
    full_samples: bool = False,
    duration_s: float | None = None,
    refresh_hz: float = 10.0,
    trace_samples: int = 2000,
    session: zenoh.Session | None = None,
    out: TextIO | None = None,
    topics: tuple[str, ...] = TOPICS,
    on_wait: Callable[[], None] | None = None,
    stop: threading.Event | None = None,
) -> dict[str, Any]:
    """Watch a rig until ``duration_s`` passes, ``stop`` is set or Ctrl-C.

    Parameters
    ----------
    rig
        Rig name; ``None`` follows the first rig that publishes.
    zenoh_config
        Zenoh JSON5 config file (ignored when ``session`` is given).
    json_output
        Print one JSON object per received message instead of the live view
        (``{"type": "samples"|"status"|"event", "rig": ..., ...}``).
    full_samples
        With ``json_output``: every record of each batch (``records``) rather than the last (``last``).
    duration_s
        Stop after this many seconds (``None``: until interrupted).
    refresh_hz
        Live view refresh rate.
    trace_samples
        Samples in the trace (2000 = 0.2 s at 10 kHz).
    session
        Use this open session instead of opening one.
    out
        Where JSON lines go (default stdout).
    topics
        With ``json_output``: print only these kinds (``puncture-rt echo``).
    on_wait
        Called if the local default session has to wait for a rig to appear.
    stop
        Ends the monitor when set (from another thread), as Ctrl-C does.

    Returns
    -------
    dict
        The subscriber's final :meth:`~TelemetrySubscriber.snapshot` (JSON-ready).

    Raises
    ------
    BrokenPipeError
        With ``json_output``: the reader of ``out`` went away (a pipe closed by ``head``).
        The monitor stops at the first line it cannot write, closes its subscriptions and
        raises it here, in the caller's thread, rather than in Zenoh's callback thread.
    """
    stream = out if out is not None else sys.stdout
    own = session is None
    sess = open_session(zenoh_config, rig=rig, wait_s=duration_s, on_wait=on_wait) if session is None else session
    lock = threading.Lock()
    closed = threading.Event()
    callback = _json_printer(stream, lock, full_samples, closed, topics) if json_output else None
    deadline = None if duration_s is None else time.monotonic() + duration_s
    stop = stop if stop is not None else threading.Event()
    try:
        with TelemetrySubscriber(sess, rig, keep_samples=0 if json_output else trace_samples,
                                 on_message=callback) as sub:
            try:
                if json_output:
                    while (deadline is None or time.monotonic() < deadline) and not closed.is_set():
                        if stop.wait(0.05):
                            break
                else:
                    _live(sub, rig, deadline, refresh_hz, stop)
            except KeyboardInterrupt:
                pass  # Ctrl-C ends the monitor normally
            snap = sub.snapshot()
        if closed.is_set():
            raise BrokenPipeError(errno.EPIPE, "the reader of the monitor's output went away")
        return snap
    finally:
        if own:
            sess.close()


def _live(sub: TelemetrySubscriber, rig: str | None, deadline: float | None, refresh_hz: float,
          stop: threading.Event) -> None:
    from rich.console import Console
    from rich.live import Live

    console = Console()
    period = 1.0 / refresh_hz
    with Live(render(sub, rig=rig), console=console, refresh_per_second=refresh_hz, transient=False) as live:
        while (deadline is None or time.monotonic() < deadline) and not stop.wait(period):
            live.update(render(sub, rig=rig, width=max(20, console.width - 32)))

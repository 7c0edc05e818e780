"""The lockstep clock: simulated time advances by exactly Δt per tick, as fast as the CPU allows.

Used by ``simulate``, the tests, and later sweeps and tuning. Deterministic for a seed.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from puncture_rt import __version__
from puncture_rt.analysis.metrics import running_samples, summarize
from puncture_rt.config.controller import ControllerName
from puncture_rt.config.loading import LoadedConfig
from puncture_rt.loop.body import LoopBody
from puncture_rt.loop.lifecycle import Command, State
from puncture_rt.loop.sinks import BlockSink
from puncture_rt.loop.wiring import build_body
from puncture_rt.recording.schema import SAMPLE_DTYPE

Progress = Callable[[int, int], None]


@dataclass
class SimResult:
    """What a lockstep run produced."""

    summary: dict[str, Any]
    samples: np.ndarray
    phase_names: list[str]
    events: list[dict[str, Any]] = field(default_factory=list)
    out_path: Path | None = None
    wall_s: float = 0.0


def simulate(
    cfg: LoadedConfig,
    *,
    controller: ControllerName | None = None,
    duration_s: float | None = None,
    out_path: Path | None = None,
    progress: Progress | None = None,
    keep_samples: bool = True,
) -> SimResult:
    """Run the configured scenario on the simulated rig in lockstep.

    Parameters
    ----------
    cfg
        Resolved run + rig configuration.
    controller
        Overrides the run's controller.
    duration_s
        Stops the scenario early (or runs the last phase longer), s.
    out_path
        MCAP file to record every sample to; None records nothing.
    progress
        Called now and then with (ticks done, ticks total).
    """
    from puncture_rt.recording.writer import McapRecorder

    run = cfg.run
    name = ControllerName(controller or run.controller)  # a plain string works too
    blocks: list[np.ndarray] = []
    events: list[dict[str, Any]] = []
    recorder: McapRecorder | None = None
    t0_wall_ns = time.time_ns()
    if out_path is not None:
        recorder = McapRecorder(out_path, t0_ns=t0_wall_ns, compression=run.recording.compression,
                                chunk_size=run.recording.chunk_size_bytes)

    def on_block(block: np.ndarray) -> None:
        if keep_samples:
            blocks.append(block)
        if recorder is not None:
            recorder.write_samples(block, phase_names)

    def on_event(t_ns: int, seq: int, kind: str, detail: dict[str, object]) -> None:
        sink.flush()
        events.append({"t_ns": t_ns, "seq": seq, "kind": kind, "detail": detail})
        if recorder is not None:
            recorder.write_event(t_ns, seq, kind, detail)

    sink = BlockSink(on_block, on_event)
    body: LoopBody = build_body(cfg, sink, controller=name)
    phase_names = body.seqn.names
    run_ns = body.seqn.nominal_ns
    if duration_s is not None:
        run_ns = body.seqn.limit_ns = round(duration_s * 1e9)
    dt_ns = round(run.gains.dt_s * 1e9)
    total = run_ns // dt_ns
    resolved = cfg.to_dict()
    resolved["run"]["controller"] = name.value
    if recorder is not None:
        recorder.write_run_metadata(resolved, phase_names, {"clock": "lockstep", "version": __version__,
                                                             "start_time_ns": t0_wall_ns})
    wall0 = time.perf_counter()
    interrupted = False
    # Ctrl-C stops in order between ticks (stop ramp recorded, file finalized), as `run` does.
    stop_requested = [False]
    old_handler = None
    if threading.current_thread() is threading.main_thread():
        def _on_sigint(_sig: int, _frame: object) -> None:
            stop_requested[0] = True

        old_handler = signal.signal(signal.SIGINT, _on_sigint)
    body.rig.open()
    try:
        body.command(Command.ARM, t_ns=0, seq=0)
        body.command(Command.START, t_ns=0, seq=0)
        seq = 0
        tick = body.tick
        report = max(total // 100, 1)
        state = State.RUNNING
        # The running ticks (+1 for the tick that stops), then at most the full stop ramp
        # (a fault ends the run at once).
        limit = total + 1 + body.stop_ramp_ticks_max
        while seq < limit:
            if stop_requested[0] and not interrupted:
                interrupted = True
                if body.state is State.RUNNING:
                    body.command(Command.STOP, t_ns=seq * dt_ns, seq=seq, reason="SIGINT")
            state = tick(seq, seq * dt_ns)
            seq += 1
            if state is State.FINISHED or state is State.FAULT:
                break
            if progress is not None and seq % report == 0:
                progress(min(seq, total), total)
        sink.flush()
        if progress is not None:
            progress(total, total)
    finally:
        body.rig.close()
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
    wall = time.perf_counter() - wall0
    samples = np.concatenate(blocks) if blocks else np.zeros(0, dtype=SAMPLE_DTYPE)
    summary = summarize(running_samples(samples), phase_names) if keep_samples else {}
    summary.update({
        "controller": resolved["run"]["controller"],
        "scenario": run.scenario.name,
        "rig": cfg.rig.name,
        "final_state": state.name.lower(),
        "fault": body.fault.to_dict() if body.fault is not None else None,
        "samples_recorded": sink.count,
        "limited_ticks": body.sup.limited_count,
        "wall_s": wall,
        "realtime_factor": (seq * run.gains.dt_s) / wall if wall > 0 else None,
        "interrupted": interrupted,
    })
    if recorder is not None:
        recorder.close(summary)
    return SimResult(summary=summary, samples=samples, phase_names=phase_names, events=events,
                     out_path=out_path, wall_s=wall)

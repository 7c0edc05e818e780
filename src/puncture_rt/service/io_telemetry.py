"""The I/O process's telemetry: the Zenoh publisher, the remote-command listener and the status pacing.

Every call is best effort: Zenoh failing never stops the recording.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from puncture_rt.config.run import RunConfig
from puncture_rt.core.errors import PunctureError
from puncture_rt.core.lifecycle import Command, state_name
from puncture_rt.service import ring as R


def _iso(t_ns: int) -> str:
    from datetime import datetime, timezone

    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).isoformat()


class TelemetryLink:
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

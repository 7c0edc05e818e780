"""The live rigs a session can reach: their liveliness tokens, with each rig's info and last status."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import zenoh

from puncture_rt.telemetry.keys import ANY_RIG, RigKeys, split_key
from puncture_rt.telemetry.subscriber import query_info


@dataclass(frozen=True)
class LiveRig:
    """One rig whose liveliness token is up.

    Attributes
    ----------
    rig
        Rig name.
    state
        Lifecycle state of its last status (``None``: no status yet, or info did not answer).
    controller
        Controller running.
    source
        ``run`` or ``replay``.
    endpoints
        Endpoints the rig listens on.
    zid
        Zenoh id of the rig's session.
    since_iso
        When it started (UTC, ISO 8601).
    since_wall_s
        The same, Unix time, s.
    """

    rig: str
    state: str | None
    controller: str | None
    source: str | None
    endpoints: tuple[str, ...]
    zid: str | None
    since_iso: str | None
    since_wall_s: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"rig": self.rig, "state": self.state, "controller": self.controller, "source": self.source,
                "endpoints": list(self.endpoints), "zid": self.zid, "since": self.since_iso,
                "since_wall_s": self.since_wall_s}


def live_rig_names(session: zenoh.Session, *, timeout_s: float = 1.0) -> list[str]:
    """Names of the rigs whose ``puncture/<rig>/alive`` liveliness token is up, sorted."""
    names = set()
    for reply in session.liveliness().get(RigKeys(ANY_RIG).alive, timeout=timeout_s):
        ok = reply.ok
        if ok is None:
            continue
        parts = split_key(str(ok.key_expr))
        if parts is not None and parts[1] == "alive":
            names.add(parts[0])
    return sorted(names)


def list_rigs(session: zenoh.Session, *, timeout_s: float = 1.0) -> list[LiveRig]:
    """Every live rig with its state, controller, endpoints and start time (from its info reply).

    Parameters
    ----------
    session
        Open Zenoh session.
    timeout_s
        Wait for the liveliness replies, and then for each info reply, s.
    """
    out = []
    for name in live_rig_names(session, timeout_s=timeout_s):
        info = query_info(session, name, timeout=timeout_s) or {}
        status = info.get("status") if isinstance(info.get("status"), dict) else {}
        assert isinstance(status, dict)
        cfg_run = ((info.get("config") or {}).get("run") or {}) if isinstance(info.get("config"), dict) else {}
        start = info.get("start_wall_s")
        out.append(LiveRig(
            rig=name,
            state=_str(status.get("state")),
            controller=_str(status.get("controller")) or _str(cfg_run.get("controller")),
            source=_str(info.get("source")),
            endpoints=tuple(str(e) for e in info.get("endpoints") or ()),
            zid=_str(info.get("zid")),
            since_iso=_str(info.get("start_time_iso")) or (_iso(start) if isinstance(start, int | float) else None),
            since_wall_s=float(start) if isinstance(start, int | float) else None,
        ))
    return out


def _str(v: object) -> str | None:
    return None if v is None else str(v)


def _iso(wall_s: float) -> str:
    from datetime import datetime, timezone

    return datetime.fromtimestamp(wall_s, tz=timezone.utc).isoformat(timespec="seconds")

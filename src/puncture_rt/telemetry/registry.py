"""The local rig registry: which loopback port is really a rig's, so a squatter cannot pose as one.

A service on the default local endpoints (:data:`~puncture_rt.telemetry.session.LOCAL_PORTS`)
writes ``<rig>.json`` (rig, pid, Zenoh id, endpoints, start time) into a directory only
its user can write (:func:`registry_dir`). A local client started without a Zenoh config
connects only to endpoints that pass :func:`verify`: the file's process is alive and
itself holds the listening socket of the endpoint's port (Linux: the socket inode of
``/proc/net/tcp`` among ``/proc/<pid>/fd``). A process that merely listens on a free port
of 7447–7450 is never connected to, so it cannot feed a client fake samples, status or
events. What is left (another process of the same user, or root) is in
docs/reliability.md.
"""

from __future__ import annotations

import json
import os
import socket
import stat
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from puncture_rt.core.errors import ConfigError
from puncture_rt.telemetry.keys import check_rig_name

_PROC = Path("/proc")


@dataclass(frozen=True)
class LocalRig:
    """A rig's registry entry.

    Attributes
    ----------
    rig
        Rig name.
    pid
        Process holding the rig's Zenoh session (the I/O process of ``run``).
    zid
        Zenoh id of that session (the ``source_id`` of every sample it publishes).
    endpoints
        Endpoints it listens on, e.g. ``["tcp/127.0.0.1:7448"]``.
    start_wall_s
        When it registered, Unix time, s.
    path
        The registry file.
    """

    rig: str
    pid: int
    zid: str
    endpoints: tuple[str, ...]
    start_wall_s: float
    path: Path


def registry_dir() -> Path:
    """``$XDG_RUNTIME_DIR/puncture-rt`` (or ``<tmp>/puncture-rt-<uid>``), created mode 0700.

    ``PUNCTURE_RT_REGISTRY`` overrides it (tests).

    Raises
    ------
    ConfigError
        If the directory exists but belongs to another user or others may write to it
        (a file there could point clients at a squatter).
    """
    env = os.environ.get("PUNCTURE_RT_REGISTRY")
    if env:
        d = Path(env)
    elif os.environ.get("XDG_RUNTIME_DIR"):
        d = Path(os.environ["XDG_RUNTIME_DIR"]) / "puncture-rt"
    else:
        d = Path(tempfile.gettempdir()) / f"puncture-rt-{os.getuid()}"
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = d.stat()
    if st.st_uid != os.getuid() or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise ConfigError(source=str(d), field="", rule="rig registry must belong to this user and be "
                          "writable by it alone (chmod 700, or remove it)")
    return d


def register(rig: str, *, zid: str, endpoints: list[str], pid: int | None = None) -> Path:
    """Write (atomically) the registry entry of a rig served by this process; returns its path."""
    check_rig_name(rig)
    d = registry_dir()
    path = d / f"{rig}.json"
    body = {"rig": rig, "pid": os.getpid() if pid is None else pid, "zid": zid, "endpoints": list(endpoints),
            "start_wall_s": time.time()}
    fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{rig}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(body, f)
    os.replace(tmp, path)
    return path


def unregister(path: Path, *, pid: int | None = None) -> None:
    """Remove a registry entry if it is still this process's (a newer rig of the same name keeps its own)."""
    entry = _read(path)
    if entry is not None and entry.pid == (os.getpid() if pid is None else pid):
        try:
            path.unlink()
        except OSError:
            pass  # already gone


def entries(rig: str | None = None) -> list[LocalRig]:
    """Every readable registry entry (of ``rig`` only, if given), newest first; not yet verified."""
    try:
        d = registry_dir()
    except (ConfigError, OSError):
        return []
    paths = [d / f"{rig}.json"] if rig is not None else sorted(d.glob("*.json"))
    found = [e for e in (_read(p) for p in paths) if e is not None]
    return sorted(found, key=lambda e: -e.start_wall_s)


def verified(rig: str | None = None) -> list[LocalRig]:
    """Registry entries whose process is alive and holds each of its listening sockets (see :func:`verify`)."""
    return [e for e in entries(rig) if verify(e)]


def verify(entry: LocalRig) -> bool:
    """Whether ``entry.pid`` is alive and listens on every ``tcp/127.0.0.1:<port>`` of its endpoints.

    Off Linux (no ``/proc/net/tcp``) only the process is checked.
    """
    try:
        os.kill(entry.pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return False  # another user's process: not ours to trust
    if not (_PROC / "net" / "tcp").is_file():
        return True
    fds = _socket_inodes(entry.pid)
    for ep in entry.endpoints:
        port = _loopback_port(ep)
        if port is None:
            return False
        inodes = listening_inodes(port)
        if not inodes or not (inodes & fds):
            return False
    return bool(entry.endpoints)


def listening_inodes(port: int, tcp_table: str | None = None) -> set[int]:
    """Socket inodes listening on ``127.0.0.1:port`` or ``0.0.0.0:port`` (from ``/proc/net/tcp``)."""
    if tcp_table is None:
        try:
            tcp_table = (_PROC / "net" / "tcp").read_text()
        except OSError:
            return set()
    want = {f"{_hex_ip('127.0.0.1')}:{port:04X}", f"{_hex_ip('0.0.0.0')}:{port:04X}"}
    out: set[int] = set()
    for line in tcp_table.splitlines()[1:]:
        cols = line.split()
        if len(cols) >= 10 and cols[3] == "0A" and cols[1].upper() in want:
            out.add(int(cols[9]))
    return out


def _hex_ip(ip: str) -> str:
    # /proc/net/tcp writes the IPv4 address as the host-order 32-bit word in hex
    return socket.inet_aton(ip)[::-1].hex().upper()


def _socket_inodes(pid: int) -> set[int]:
    out: set[int] = set()
    try:
        fds = list((_PROC / str(pid) / "fd").iterdir())
    except OSError:
        return out
    for fd in fds:
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def _loopback_port(endpoint: str) -> int | None:
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or host != "127.0.0.1" or not port.isdigit():
        return None
    return int(port)


def _read(path: Path) -> LocalRig | None:
    try:
        raw = json.loads(path.read_text())
        return LocalRig(rig=str(raw["rig"]), pid=int(raw["pid"]), zid=str(raw["zid"]),
                        endpoints=tuple(str(e) for e in raw["endpoints"]),
                        start_wall_s=float(raw["start_wall_s"]), path=path)
    except (OSError, ValueError, KeyError, TypeError):
        return None  # gone, half-written by a crashed writer, or not ours: ignored

"""Network helpers for tests that open real Zenoh sessions on loopback."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from contextlib import contextmanager

import zenoh

from puncture_rt.telemetry.session import loopback_overrides, open_session


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def loopback_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(rig session listening on a free loopback port, remote session connected to it); both closed after."""
    port = free_port()
    rig = open_session(overrides=loopback_overrides(listen=[port]))
    try:
        remote = open_session(overrides=loopback_overrides(connect=[port]))
    except BaseException:
        rig.close()
        raise
    try:
        yield rig, remote
    finally:
        remote.close()
        rig.close()

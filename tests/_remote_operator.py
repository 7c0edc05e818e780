"""A remote operator for tests of ``run --wait-for-start``: a Zenoh client on loopback, in a thread.

The service listens on a free loopback port with the example ACL and users
(:func:`service_overrides`); the operator waits for the run's file (the service is up
then), opens the example operator's client session to that port and runs its script.
Every wait is bounded (generous hang timeouts), never a wall-clock assertion.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from puncture_rt.telemetry.commands import CommandResult, send_command
from puncture_rt.telemetry.session import open_session

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: the service's Zenoh config: access control and authentication on (remote commands need both)
SERVICE_ZENOH = CONFIGS / "zenoh-acl-example.json5"
#: how long the operator waits for the service's file, s
WAIT_S = 60.0
#: how long after its script the operator lets the service run before its fallback stop, s
GRACE_S = 120.0


def service_overrides(port: int) -> dict[str, Any]:
    """The service's Zenoh overrides: listen on ``tcp/127.0.0.1:<port>``, the example users' dictionary."""
    return {"listen/endpoints": [f"tcp/127.0.0.1:{port}"],
            "transport/auth/usrpwd/dictionary_file": str(CONFIGS / "zenoh-users-example.txt")}


def wait_for(path: Path, timeout_s: float = WAIT_S) -> bool:
    """Wait (bounded) until ``path`` exists; whether it does."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not path.exists():
        time.sleep(0.1)
    return path.exists()


def send_until(sess: Any, rig: str, cmd: str, want: Callable[[CommandResult], bool], *, attempts: int = 240,
               request_id: str = "", assignment: str | None = None,
               outcome_timeout: float = 1.0) -> CommandResult | None:
    """Send ``cmd`` until ``want`` holds for the answer (routes take a moment to propagate); the last answer.

    None when no attempt got one. Each attempt has its own request id (``<request_id>-<attempt>``):
    reuse a ``request_id`` and the rig's event history answers with an earlier attempt's outcome.
    """
    r = None
    for attempt in range(attempts):
        r = send_command(sess, rig, cmd, request_id=f"{request_id or cmd}-{attempt}", sender="test",
                         outcome_timeout=outcome_timeout, assignment=assignment)
        if want(r):
            return r
        time.sleep(0.25)
    return r


def outcome(r: CommandResult) -> str | None:
    """The kind of the rig's answer (``command_accepted``, ``command_refused``, ...), None: no answer."""
    return r.event.get("kind") if r.event is not None else None


class Operator:
    """``script(session)`` in a daemon thread once ``ready`` exists, on a client session to ``port``.

    With ``stop_rig``: should the service still be up :data:`GRACE_S` after the script
    (it failed, or the rig latched a fault it did not expect), the operator sends that rig
    a ``stop`` (accepted armed, latched or running), so that the test's ``run`` returns
    and fails on its assertions, with the script's outcomes, instead of waiting for a
    start that never comes. An exception of the script is re-raised by ``__exit__``.
    """

    def __init__(self, port: int, ready: Path, script: Callable[[Any], None], *, stop_rig: str | None = None) -> None:
        self.port = port
        self.ready = ready
        self.script = script
        self.stop_rig = stop_rig
        self.error: BaseException | None = None
        self.stopped = False  # whether the fallback stop was sent
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._main, daemon=True)

    def _main(self) -> None:
        wait_for(self.ready)
        sess = open_session(CONFIGS / "zenoh-client-operator-example.json5",
                            overrides={"connect/endpoints": [f"tcp/127.0.0.1:{self.port}"],
                                       "connect/timeout_ms": 5000})
        try:
            try:
                self.script(sess)
            except BaseException as exc:  # kept for __exit__; the fallback stop still runs
                self.error = exc
            if self.stop_rig is not None and not self._done.wait(GRACE_S):
                self.stopped = True
                send_until(sess, self.stop_rig, "stop", lambda r: outcome(r) == "command_accepted",
                           attempts=40, request_id="fallback-stop")
        finally:
            sess.close()

    def __enter__(self) -> "Operator":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join(timeout=10)
        if self.error is not None and exc[0] is None:
            raise AssertionError(f"the operator's script failed: {self.error!r}") from self.error

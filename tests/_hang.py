"""The one timeout of tests that wait on something: long enough that only a hang reaches it.

No test asserts a wall-clock bound (a loaded host makes any such bound fail); a test waits
on an event or a condition and gives up after :data:`HANG_S`, which only a hang reaches.
"""

from __future__ import annotations

import time
from collections.abc import Callable

#: Seconds after which a wait counts as a hang. Generous on purpose: a shared host at load 5
#: has taken 5-10 s to route a Zenoh declaration.
HANG_S = 60.0


def wait_until(pred: Callable[[], bool], timeout: float = HANG_S, poll_s: float = 0.01) -> bool:
    """Poll ``pred`` until it holds or ``timeout`` seconds pass; return whether it held."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())

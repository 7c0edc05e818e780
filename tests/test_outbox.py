"""The events' outbox: order, never blocking the sender, a bounded drain at close, counted losses."""

from __future__ import annotations

import threading

from _hang import HANG_S, wait_until
from puncture_rt.telemetry.outbox import EventOutbox


def test_puts_in_order_and_close_drains_everything() -> None:
    out: list[bytes] = []

    def put(p: bytes) -> bool:
        out.append(p)
        return True

    box = EventOutbox(put)
    for i in range(500):
        assert box.send(b"%d" % i)
    assert box.close(HANG_S)
    assert out == [b"%d" % i for i in range(500)] and box.dropped == 0 and box.pending == 0


def test_a_blocked_put_never_blocks_the_sender_and_a_full_outbox_counts_drops() -> None:
    release = threading.Event()
    entered = threading.Event()
    out: list[bytes] = []

    def put(p: bytes) -> bool:
        entered.set()
        release.wait(HANG_S)  # a congested link: Zenoh's BLOCK put waits for room
        out.append(p)
        return True

    box = EventOutbox(put, capacity=3)
    assert box.send(b"a") and entered.wait(HANG_S)
    assert [box.send(p) for p in (b"b", b"c", b"d", b"e")] == [True, True, True, False]
    assert box.dropped == 1 and box.pending == 4
    release.set()
    assert box.close(HANG_S)
    assert out == [b"a", b"b", b"c", b"d"]


def test_close_gives_up_after_its_timeout_and_counts_what_was_left() -> None:
    release = threading.Event()
    entered = threading.Event()

    def put(_p: bytes) -> bool:
        entered.set()
        return release.wait(HANG_S)

    box = EventOutbox(put)
    box.send(b"stuck")
    assert entered.wait(HANG_S)
    box.send(b"left")
    assert not box.close(timeout_s=0.01)  # the drain cannot finish while the put is stuck
    assert box.dropped == 1 and not box.send(b"late") and box.dropped == 2
    release.set()


def test_a_put_that_raises_does_not_stop_the_outbox() -> None:
    out: list[bytes] = []

    def put(p: bytes) -> bool:
        if p == b"bad":
            raise RuntimeError("boom")
        out.append(p)
        return True

    box = EventOutbox(put)
    for p in (b"x", b"bad", b"y"):
        box.send(p)
    assert wait_until(lambda: box.pending == 0, HANG_S) and box.close(HANG_S)
    assert out == [b"x", b"y"] and box.failed == 1

"""The shared-memory ring between the loop process and the I/O process.

One producer (the loop), one consumer (the I/O process), fixed-size records, no locks,
no blocking. One :class:`multiprocessing.shared_memory.SharedMemory` block holds:

* a header of int64 slots (head/tail counters on their own cache lines, drop counters
  and a small control block: stop request, command mailbox, loop state, heartbeat);
* the sample ring: ``capacity`` records of :data:`~puncture_rt.core.sample.SAMPLE_DTYPE`
  (a power of two, so the index is ``counter & mask``);
* the event ring: ``event_capacity`` fixed records of :data:`EVENT_RECORD_BYTES` bytes
  (t_ns, seq, kind, JSON detail).

The block is named ``puncture_rt_<pid>_<token>`` (:data:`SEGMENT_PREFIX`, the creator's pid)
and kept out of :mod:`multiprocessing.resource_tracker`: the creator unlinks it on
:meth:`SharedRing.close`, the I/O process unlinks it when it finds the creator dead
(:meth:`SharedRing.unlink`), and :func:`sweep_stale` removes the blocks of dead pids that a
``kill -9`` of both processes left in ``/dev/shm``. (The tracker would instead print a
"leaked shared_memory" warning and, in Python 3.11, unlink the block under the I/O process.)

The command mailbox (remote ``arm``/``start``/``recover``) is a bounded queue of
:data:`MAILBOX_SLOTS` codes in the header; the loop drains it at each poll
(:meth:`SharedRing.next_command`). ``stop`` never goes through it: it is the
``STOP_REQ`` slot, which the loop reads first at every poll, so no number of queued
commands can delay it.

Counters only grow (int64: no wrap in practice). The producer writes a record and then
publishes it by storing ``head + 1``; the consumer copies records and then stores the new
tail. A full ring drops the record and counts it; the producer never waits.

Memory ordering: CPython performs the record write and the counter store as separate
C calls, in program order; on x86-64 (TSO) stores are seen in that order by the other
core. Weakly ordered CPUs (ARM) would need a barrier here; that is not handled.
"""

from __future__ import annotations

import json
import os
import secrets
import struct
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any, Final

import numpy as np

from puncture_rt.core.errors import RecordingError
from puncture_rt.core.lifecycle import Command
from puncture_rt.core.sample import FIELDS, SAMPLE_DTYPE

# ---- header slots (int64 each); head and tail counters sit on separate 64-byte lines
S_HEAD: Final = 0
S_TAIL: Final = 8
E_HEAD: Final = 16
E_TAIL: Final = 24
S_DROPS: Final = 32
E_DROPS: Final = 33
IO_HEARTBEAT_NS: Final = 34   # time.monotonic_ns() of the I/O process's last pass
LOOP_DONE: Final = 35         # 1 when the loop has emitted its last record
STOP_REQ: Final = 36          # nonzero: the I/O process asks the loop to stop (a STOP_* code)
STOP_ACK: Final = 37          # the STOP_REQ code the loop has acted on (0: none yet)
IO_ERROR: Final = 38          # nonzero: the I/O process lost its recording (errno, or -1)
T0_WALL_NS: Final = 39        # wall time (ns since the epoch) of the clock's t0, the samples' t_ns = 0 (0: not yet)
STATE: Final = 41             # lifecycle state (int), updated by the loop now and then
LAST_SEQ: Final = 42          # last executed tick
IO_READY: Final = 43          # 1 when the I/O process has opened its outputs
CMD_HEAD: Final = 44          # remote commands posted by the I/O process (counter) ...
CMD_TAIL: Final = 45          # ... and taken by the loop (counter)
MAILBOX_SLOTS: Final = 8      # bounded: a flood of commands is refused, never queued without end
_CMD_CODES: Final = 46        # MAILBOX_SLOTS command codes
_CMD_RESULTS: Final = 46 + MAILBOX_SLOTS  # MAILBOX_SLOTS results: seq * 4 + (1 accepted | 2 refused)
SET_PARAM: Final = 46 + 2 * MAILBOX_SLOTS      # a live gain change (one at a time): the gain's slot (service.gains),
SET_VALUE: Final = 47 + 2 * MAILBOX_SLOTS      # ... its value (float64 bits); after applying, the loop puts the tick's seq
#                                                and t_ns in these two (the I/O process records the change)
HEADER_SLOTS: Final = 64
HEADER_BYTES: Final = HEADER_SLOTS * 8
assert SET_VALUE < HEADER_SLOTS

STOP_IO_SIGTERM: Final = 1
STOP_REMOTE: Final = 2
STOP_IO_ERROR: Final = 3
STOP_REASONS: Final[dict[int, str]] = {STOP_IO_SIGTERM: "SIGTERM (I/O process)", STOP_REMOTE: "remote stop",
                                       STOP_IO_ERROR: "recording failed (I/O process)"}

# the mailbox's codes are the one command set's (core.lifecycle.Command.code)
CMD_STOP: Final = Command.STOP.code
CMD_ARM: Final = Command.ARM.code
CMD_START: Final = Command.START.code
CMD_RECOVER: Final = Command.RECOVER.code

#: Shared-memory block names start with this, then ``<creator pid>_``.
SEGMENT_PREFIX: Final = "puncture_rt_"
_SHM_DIR: Final = "/dev/shm"

#: One event record: t_ns, seq, kind (32 bytes), detail length, detail JSON.
EVENT_RECORD_BYTES: Final = 2048
_EVENT_HEAD = struct.Struct("<qq32sI")
_EVENT_MAX_DETAIL: Final = EVENT_RECORD_BYTES - _EVENT_HEAD.size

_STRUCT_CODES: Final = {"<u8": "Q", "<i8": "q", "<f8": "d", "u1": "B"}
#: struct layout equal to SAMPLE_DTYPE's packed bytes (checked at import).
SAMPLE_STRUCT: Final = struct.Struct("<" + "".join(_STRUCT_CODES[t] for _, t, _, _ in FIELDS))
if SAMPLE_STRUCT.size != SAMPLE_DTYPE.itemsize:  # pragma: no cover - guards a schema change
    raise AssertionError("SAMPLE_STRUCT does not match SAMPLE_DTYPE")


def _pow2(n: int) -> int:
    return 1 << max(int(n) - 1, 1).bit_length()


def _untrack(shm: shared_memory.SharedMemory) -> None:
    """Keep the block out of the resource tracker: its lifetime is ours (module docstring)."""
    from multiprocessing import resource_tracker

    try:
        resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001 - no tracker running: nothing to unregister
        pass


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def sweep_stale(shm_dir: str = _SHM_DIR) -> list[str]:
    """Unlink the ring blocks whose creating process is gone (left by ``kill -9``).

    A block still mapped by a live I/O process stays valid for it after the unlink.

    Returns
    -------
    list of str
        Names of the blocks removed.
    """
    removed: list[str] = []
    try:
        names = os.listdir(shm_dir)
    except OSError:
        return removed  # no /dev/shm (not Linux): nothing to sweep
    for entry in names:
        if not entry.startswith(SEGMENT_PREFIX):
            continue
        pid_s = entry[len(SEGMENT_PREFIX):].split("_", 1)[0]
        if not pid_s.isdigit() or _pid_alive(int(pid_s)):
            continue
        try:
            os.unlink(os.path.join(shm_dir, entry))
            removed.append(entry)
        except OSError:
            pass  # raced with another sweeper, or not ours to remove
    return removed


@dataclass(frozen=True, slots=True)
class RingSpec:
    """What a process needs to attach to a ring (picklable).

    Attributes
    ----------
    name
        Shared-memory block name.
    capacity
        Sample records (power of two).
    event_capacity
        Event records (power of two).
    """

    name: str
    capacity: int
    event_capacity: int

    @property
    def nbytes(self) -> int:
        """Size of the shared-memory block, bytes."""
        return HEADER_BYTES + self.capacity * SAMPLE_DTYPE.itemsize + self.event_capacity * EVENT_RECORD_BYTES


#: the empty block :meth:`SharedRing.read_samples` returns views of
_EMPTY = np.zeros(0, dtype=SAMPLE_DTYPE)


class SharedRing:
    """Both ends of the ring over one shared-memory block.

    Create it in the loop process with :meth:`create`, attach in the I/O process with
    :meth:`attach`. The producer side (:meth:`emit`, :meth:`event`) is a loop-body
    :class:`~puncture_rt.tick.body.Sink`; the consumer side is :meth:`read_samples` /
    :meth:`read_events`.

    Parameters
    ----------
    shm
        The shared-memory block.
    spec
        Its layout.
    owner
        True in the creating process (which unlinks the block on :meth:`close`).
    """

    __slots__ = ("spec", "_shm", "_owner", "hdr", "hdr_f", "_hdr_raw", "_buf", "_samples", "_mask", "_emask", "_off_s",
                 "_off_e", "_head", "_tail_cache", "_ehead", "_etail_cache", "_pack", "_size", "_scratch", "_scratch_mv",
                 "blackbox_samples", "drops", "event_drops", "_cmd_head")

    def __init__(self, shm: shared_memory.SharedMemory, spec: RingSpec, *, owner: bool) -> None:
        self.spec = spec
        self._shm = shm
        self._owner = owner
        buf: memoryview = shm.buf  # type: ignore[assignment]  # typeshed: memoryview | None
        self._buf: memoryview = buf
        self._hdr_raw = buf[:HEADER_BYTES]
        self.hdr = self._hdr_raw.cast("q")
        self.hdr_f = self._hdr_raw.cast("d")  # the same slots as float64 (SET_VALUE)
        self._off_s = HEADER_BYTES
        self._off_e = HEADER_BYTES + spec.capacity * SAMPLE_DTYPE.itemsize
        self._samples = np.frombuffer(buf, dtype=SAMPLE_DTYPE, count=spec.capacity, offset=self._off_s)
        self._mask = spec.capacity - 1
        self._emask = spec.event_capacity - 1
        self._size = SAMPLE_DTYPE.itemsize
        self._pack = SAMPLE_STRUCT.pack_into
        self._scratch = bytearray(SAMPLE_DTYPE.itemsize)
        self._scratch_mv = memoryview(self._scratch)
        self._head = self.hdr[S_HEAD]
        self._tail_cache = self.hdr[S_TAIL]
        self._ehead = self.hdr[E_HEAD]
        self._etail_cache = self.hdr[E_TAIL]
        self.blackbox_samples = 0
        self.drops = 0
        self.event_drops = 0
        self._cmd_head = self.hdr[CMD_HEAD]

    # ------------------------------------------------------------------ construction
    @classmethod
    def create(cls, capacity: int, event_capacity: int = 256) -> "SharedRing":
        """Allocate a zeroed ring (capacity rounded up to a power of two), owned by this process.

        Stale blocks of dead processes are swept first (:func:`sweep_stale`).
        """
        cap = _pow2(capacity)
        ecap = _pow2(event_capacity)
        size = HEADER_BYTES + cap * SAMPLE_DTYPE.itemsize + ecap * EVENT_RECORD_BYTES
        sweep_stale()
        name = f"{SEGMENT_PREFIX}{os.getpid()}_{secrets.token_hex(4)}"
        where = os.path.join(_SHM_DIR, name)
        try:
            st = os.statvfs(_SHM_DIR)
        except OSError:
            st = None  # no /dev/shm to ask: the create below reports what is wrong
        # tmpfs allocates on first touch: a ring larger than the free space would SIGBUS mid-run
        if st is not None and size > st.f_bavail * st.f_frsize:
            raise RecordingError(path=where, reason=f"the shared-memory ring needs {size} bytes but "
                                 f"{_SHM_DIR} has {st.f_bavail * st.f_frsize} free (loop.ring_capacity)")
        try:
            shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        except OSError as exc:
            raise RecordingError(path=where, reason=f"cannot create the shared-memory ring of {size} bytes: "
                                 f"{exc.strerror or exc}") from None
        _untrack(shm)
        # a new POSIX shared-memory object is zero-filled (ftruncate): counters start at 0
        return cls(shm, RingSpec(shm.name, cap, ecap), owner=True)

    @classmethod
    def attach(cls, spec: RingSpec) -> "SharedRing":
        """Attach to a ring created by another process."""
        shm = shared_memory.SharedMemory(name=spec.name)
        _untrack(shm)  # Python 3.11 registers attachments too
        return cls(shm, spec, owner=False)

    def unlink(self) -> None:
        """Remove the block's name (the I/O process does this when the loop process died)."""
        try:
            os.unlink(os.path.join(_SHM_DIR, self.spec.name.lstrip("/")))
        except OSError:
            pass  # already gone

    def close(self) -> None:
        """Release the mapping; the owner also unlinks the block. Safe to call twice."""
        if self._shm is None:
            return
        self.hdr.release()
        self.hdr_f.release()
        self._hdr_raw.release()
        self._samples = None  # type: ignore[assignment]
        self._buf = None  # type: ignore[assignment]
        shm = self._shm
        self._shm = None  # type: ignore[assignment]
        shm.close()
        if self._owner:
            self.unlink()  # not shm.unlink(): it would also unregister from the tracker, which never had it

    # ------------------------------------------------------------------ producer (loop)
    def _full(self, h: int) -> bool:
        """The ring looked full at head ``h``: re-read the consumer's tail; count a drop if it still is."""
        self._tail_cache = self.hdr[S_TAIL]
        if h - self._tail_cache > self._mask:
            self.drops += 1
            self.hdr[S_DROPS] = self.drops
            return True
        return False

    def emit(self, rec: tuple[int | float, ...]) -> None:
        """Write one sample (FIELD_NAMES order); count a drop if the ring is full. Never blocks.

        Packed into a scratch record and handed on as :meth:`emit_row`: one slot claim and one
        publish for both (this is the slow path: ticks outside the compiled one).
        """
        self._pack(self._scratch, 0, *rec)
        self.emit_row(self._scratch_mv)

    def emit_row(self, raw: memoryview) -> None:
        """Write the sample whose bytes are ``raw`` (one SAMPLE_DTYPE record a kernel filled). Never blocks.

        The per-tick hand-off of ``run``: no calls but the one memcpy while the ring has room
        (the tail is re-read only when the cached one says full), then the head is published.
        """
        h = self._head
        if h - self._tail_cache > self._mask and self._full(h):
            return
        off = self._off_s + (h & self._mask) * self._size
        self._buf[off:off + self._size] = raw  # one memcpy
        h += 1
        self._head = h
        self.hdr[S_HEAD] = h

    def event(self, t_ns: int, seq: int, kind: str, detail: dict[str, object]) -> None:
        """Write one event record (detail as JSON, truncated to fit). Never blocks.

        A ``fault`` event gets ``blackbox``: the seq range of the samples kept before it
        (:attr:`blackbox_samples`); every sample is recorded, so the range is in the file.
        """
        if kind == "fault" and self.blackbox_samples:
            detail = {**detail, "blackbox": {"first_seq": max(0, seq - self.blackbox_samples), "last_seq": seq,
                                             "samples": min(seq, self.blackbox_samples) + 1}}
        h = self._ehead
        if h - self._etail_cache > self._emask:
            self._etail_cache = self.hdr[E_TAIL]
            if h - self._etail_cache > self._emask:
                self.event_drops += 1
                self.hdr[E_DROPS] = self.event_drops
                return
        raw = json.dumps(detail, default=str).encode()
        if len(raw) > _EVENT_MAX_DETAIL:
            raw = json.dumps({"truncated": True, "bytes": len(raw)}).encode()
        off = self._off_e + (h & self._emask) * EVENT_RECORD_BYTES
        _EVENT_HEAD.pack_into(self._buf, off, int(t_ns), int(seq), kind.encode()[:32], len(raw))
        start = off + _EVENT_HEAD.size
        self._buf[start:start + len(raw)] = raw
        h += 1
        self._ehead = h
        self.hdr[E_HEAD] = h

    # ------------------------------------------------------------------ consumer (I/O)
    def pending(self) -> int:
        """Samples written and not yet read."""
        return self.hdr[S_HEAD] - self.hdr[S_TAIL]

    def read_samples(self, max_n: int = 1 << 16) -> np.ndarray:
        """Copy out up to ``max_n`` pending samples (oldest first) and free their slots.

        Called every poll of the I/O process (about 20 samples at 10 kHz), so it is kept to
        a few C-level calls: one copy as bytes (a structured ``.copy()`` goes field by field,
        ~13 µs for 20 samples) and one ``frombuffer``.
        """
        hdr = self.hdr
        tail = hdr[S_TAIL]
        n = hdr[S_HEAD] - tail
        if n > max_n:
            n = max_n
        if n <= 0:
            return _EMPTY[:0]  # a new empty view: np.zeros of a structured dtype costs ~5 µs
        size, base = self._size, self._off_s
        i = tail & self._mask
        first = self._mask + 1 - i  # slots before the end of the ring
        if n <= first:
            raw = bytearray(self._buf[base + i * size:base + (i + n) * size])
        else:
            raw = bytearray(self._buf[base + i * size:base + (i + first) * size])
            raw += self._buf[base:base + (n - first) * size]
        hdr[S_TAIL] = tail + n
        return np.frombuffer(raw, SAMPLE_DTYPE)  # positional: the dtype keyword costs ~0.7 µs more

    def read_events(self) -> list[dict[str, Any]]:
        """Decode and free every pending event (``t_ns``, ``seq``, ``kind``, ``detail``)."""
        tail = self.hdr[E_TAIL]
        head = self.hdr[E_HEAD]
        out: list[dict[str, Any]] = []
        for j in range(tail, head):
            off = self._off_e + (j & self._emask) * EVENT_RECORD_BYTES
            t_ns, seq, kind, n = _EVENT_HEAD.unpack_from(self._buf, off)
            start = off + _EVENT_HEAD.size
            detail = json.loads(bytes(self._buf[start:start + n]))
            out.append({"t_ns": t_ns, "seq": seq, "kind": kind.rstrip(b"\x00").decode(), "detail": detail})
        self.hdr[E_TAIL] = head
        return out

    # ------------------------------------------------------------------ command mailbox
    def post_command(self, code: int) -> int | None:
        """I/O side: queue one command code; its sequence number, or None when the mailbox is full."""
        h = self._cmd_head
        if h - self.hdr[CMD_TAIL] >= MAILBOX_SLOTS:
            return None
        self.hdr[_CMD_CODES + (h % MAILBOX_SLOTS)] = code
        h += 1
        self._cmd_head = h
        self.hdr[CMD_HEAD] = h
        return h

    def post_set(self, slot: int, value: float) -> int | None:
        """I/O side: queue a live gain change (``Command.SET``); its sequence number, or None when full.

        One at a time: the caller posts the next only after :meth:`command_result` answered.
        """
        self.hdr[SET_PARAM] = int(slot)
        self.hdr_f[SET_VALUE] = float(value)
        return self.post_command(Command.SET.code)

    def command_result(self, seq: int) -> bool | None:
        """I/O side: True accepted, False refused, None not handled yet (``seq`` from :meth:`post_command`)."""
        v = self.hdr[_CMD_RESULTS + ((seq - 1) % MAILBOX_SLOTS)]
        if v >> 2 != seq:
            return None
        return (v & 3) == 1

    def next_command(self) -> tuple[int, int]:
        """Loop side: ``(seq, code)`` of the oldest queued command, or ``(0, 0)`` when empty.

        The caller answers each with :meth:`ack_command` before taking the next one.
        """
        t = self.hdr[CMD_TAIL]
        if t >= self.hdr[CMD_HEAD]:
            return 0, 0
        return t + 1, self.hdr[_CMD_CODES + (t % MAILBOX_SLOTS)]

    def ack_command(self, seq: int, accepted: bool) -> None:
        """Loop side: publish the outcome of command ``seq`` and free its slot."""
        self.hdr[_CMD_RESULTS + ((seq - 1) % MAILBOX_SLOTS)] = (seq << 2) | (1 if accepted else 2)
        self.hdr[CMD_TAIL] = seq

    # ------------------------------------------------------------------ counters
    @property
    def written(self) -> int:
        """Samples written by the producer."""
        return self.hdr[S_HEAD]

    def counters(self) -> dict[str, int]:
        """Head/tail/drop counters, for reports."""
        h = self.hdr
        return {"samples_written": h[S_HEAD], "samples_read": h[S_TAIL], "sample_drops": h[S_DROPS],
                "events_written": h[E_HEAD], "events_read": h[E_TAIL], "event_drops": h[E_DROPS],
                "capacity": self.spec.capacity, "event_capacity": self.spec.event_capacity}

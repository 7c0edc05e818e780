"""Let clients of both Foxglove WebSocket subprotocol names reach the foxglove-sdk server.

foxglove-sdk (0.16 and later) accepts only the subprotocol ``foxglove.sdk.v1``. The
official JavaScript client ``@foxglove/ws-protocol`` (0.8), Lichtblick and Foxglove
Studio releases before the rename offer only ``foxglove.websocket.v1``, and get
HTTP 400. Foxglove states that the two names denote the same protocol (the rename
changed nothing on the wire), so this relay listens on the public port, and in the
opening handshake of a client that offers only ``foxglove.websocket.v1`` it asks the SDK
server (on a private loopback port) for ``foxglove.sdk.v1`` and answers the client with
the name it offered. ``Sec-WebSocket-Accept`` depends only on the client's key, so the
handshake stays valid. After the handshake, client bytes go to the server unchanged; server
messages go to the client through a per-client queue (:class:`ClientQueue`), unchanged
but for the data messages that queue drops when the client reads slower than the rig
publishes: the relay always reads the SDK's output, so it is the relay that knows, per
client and per message, what was not sent.
"""

from __future__ import annotations

import asyncio
import re
import socket
import threading
from collections import deque
from collections.abc import Callable
from typing import Any, Final

LEGACY: Final = "foxglove.websocket.v1"
SDK: Final = "foxglove.sdk.v1"
_HEAD_LIMIT: Final = 64 * 1024
_PROTO_RE: Final = re.compile(rb"^sec-websocket-protocol:(.*)$", re.IGNORECASE | re.MULTILINE)


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """The client's handshake as the SDK must see it, and whether it offered only the legacy name.

    Parameters
    ----------
    head
        The HTTP request head, up to and including the blank line.
    """
    offered = [p.strip() for m in _PROTO_RE.finditer(head) for p in m.group(1).decode("latin-1").split(",")]
    if SDK in offered or LEGACY not in offered:
        return head, False
    lines = [ln for ln in head.split(b"\r\n") if not _PROTO_RE.match(ln)]
    # lines end with "", "" (the blank line); put the header before them
    lines.insert(len(lines) - 2, f"Sec-WebSocket-Protocol: {SDK}".encode())
    return b"\r\n".join(lines), True


def rewrite_response(head: bytes) -> bytes:
    """The SDK's handshake answer with the subprotocol renamed to the one the client offered."""
    return _PROTO_RE.sub(f"Sec-WebSocket-Protocol: {LEGACY}\r".encode(), head)


class SubprotocolRelay:
    """A TCP relay from ``host:port`` to the SDK server at ``127.0.0.1:upstream_port``.

    The listening socket is bound in the constructor, so a busy port raises at once.

    Parameters
    ----------
    host, port
        Where Foxglove clients connect (port 0: any free port, see :attr:`port`).
    backlog
        Data messages (MessageData) each client may have queued; beyond it the oldest is
        dropped and counted (:attr:`ClientTally.queue_dropped`). Control messages are never dropped.

    Raises
    ------
    OSError
        The address cannot be bound (in use, not local, no permission).
    """

    def __init__(self, host: str, port: int, *, backlog: int = 1024) -> None:
        self.backlog = int(backlog)
        self._sock = socket.create_server((host, port), family=socket.AF_INET6 if ":" in host else socket.AF_INET)
        self.port = int(self._sock.getsockname()[1])
        self._upstream = 0
        self._upstream_gaps: Callable[[int, int], int] | None = None
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Future[None] | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._main, name="foxglove-relay", daemon=True)
        self.connections = 0
        self.legacy_connections = 0
        #: one tally per client connection (see ClientTally)
        self.clients: list[ClientTally] = []

    def start(self, upstream_port: int, upstream_gaps: Callable[[int, int], int] | None = None) -> None:
        """Start relaying to the SDK server at ``127.0.0.1:upstream_port`` (a daemon thread).

        ``upstream_gaps``: see :class:`ClientTally`.
        """
        self._upstream = int(upstream_port)
        self._upstream_gaps = upstream_gaps
        self._thread.start()
        self._ready.wait(5.0)

    def stop(self) -> None:
        """Close the listening socket and every relayed connection."""
        if self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(lambda: self._stop.done() or self._stop.set_result(None))  # type: ignore[union-attr]
            self._thread.join(5.0)
        self._sock.close()

    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._serve())
        finally:
            self._loop.close()

    async def _serve(self) -> None:
        self._stop = self._loop.create_future()
        writers: set[asyncio.StreamWriter] = set()

        async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            writers.add(writer)
            try:
                await self._relay(reader, writer)
            finally:
                writers.discard(writer)

        server = await asyncio.start_server(client, sock=self._sock, limit=_HEAD_LIMIT)
        self._ready.set()
        async with server:
            await self._stop
            for w in list(writers):
                w.close()
        server.close()

    async def _relay(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await reader.readuntil(b"\r\n\r\n")
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, ConnectionError):
            writer.close()
            return
        head, legacy = rewrite_request(head)
        try:
            up_r, up_w = await asyncio.open_connection("127.0.0.1", self._upstream, limit=_HEAD_LIMIT)
        except OSError:
            writer.write(b"HTTP/1.1 502 Bad Gateway\r\nContent-Length: 0\r\n\r\n")
            writer.close()
            return
        self.connections += 1
        self.legacy_connections += int(legacy)
        up_w.write(head)
        try:
            answer = await up_r.readuntil(b"\r\n\r\n")
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, ConnectionError):
            writer.close()
            up_w.close()
            return
        writer.write(rewrite_response(answer) if legacy else answer)
        tally = ClientTally(self.connections, self._upstream_gaps)
        self.clients.append(tally)
        queue = ClientQueue(self.backlog, tally)
        try:
            await asyncio.gather(_pipe(reader, up_w, tally.from_client), _pipe_down(up_r, writer, queue))
        finally:
            tally.connected = False


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter,
                on_message: Callable[[int, bytes], None] | None = None) -> None:
    frames = WsFrames()
    try:
        while data := await src.read(1 << 16):
            dst.write(data)  # unchanged: the tally only reads along
            if on_message is not None:
                for op, payload in frames.feed(data):
                    on_message(op, payload)
            await dst.drain()
    except (ConnectionError, OSError):
        pass
    finally:
        try:
            dst.close()
        except RuntimeError:  # event loop closing
            pass


#: Bytes handed to a client's socket per write: the client's socket is never given more than
#: this beyond its transport's high-water mark, so a stalled client's backlog stays in ClientQueue,
#: where it is bounded and counted, not in an unbounded transport buffer.
_WRITE_CHUNK: Final = 64 * 1024


async def _pipe_down(src: asyncio.StreamReader, dst: asyncio.StreamWriter, queue: ClientQueue) -> None:
    """Server → client: always read the server, queue each message, write as fast as the client reads."""
    frames = WsFrames()
    wake = asyncio.Event()
    ended = False

    async def pump() -> None:
        while True:
            await wake.wait()
            wake.clear()
            while chunk := queue.take(_WRITE_CHUNK):
                dst.write(chunk)
                await dst.drain()
            if ended:
                return

    task = asyncio.ensure_future(pump())
    try:
        while data := await src.read(1 << 16):
            for op, payload, raw in frames.feed_raw(data):
                queue.put(op, payload, raw)
            wake.set()
    except (ConnectionError, OSError):
        pass
    finally:
        ended = True
        wake.set()
        try:
            await asyncio.wait_for(task, 1.0)  # what is queued, if the client still reads
        except (TimeoutError, ConnectionError, OSError):
            pass
        try:
            dst.close()
        except RuntimeError:  # event loop closing
            pass


class ClientQueue:
    """The messages waiting for one client: bounded in data messages, oldest data dropped first.

    The same policy as foxglove-sdk's own per-client queue (``message_backlog_size``), but
    here every drop is counted in the client's :class:`ClientTally` by topic.

    Parameters
    ----------
    limit
        Data messages (MessageData, opcode 0x01) that may wait; control messages do not count
        and are never dropped.
    tally
        Told of each message the server sent (it maps subscriptions to topics) and each drop.
    """

    def __init__(self, limit: int, tally: ClientTally) -> None:
        self.limit = max(1, int(limit))
        self._tally = tally
        self._q: deque[tuple[bytes, str | None]] = deque()
        self._data = 0

    def put(self, op: int, payload: bytes, raw: bytes) -> None:
        """Queue one server message (``raw``: its frames as sent); drop the oldest data beyond the limit."""
        topic = self._tally.from_server(op, payload)
        self._q.append((raw, topic))
        if topic is not None:
            self._data += 1
        while self._data > self.limit:
            self._drop_oldest_data()

    def _drop_oldest_data(self) -> None:
        for i, (_raw, topic) in enumerate(self._q):
            if topic is not None:
                del self._q[i]  # i is small: control messages (advertise, ...) are few
                self._data -= 1
                self._tally.dropped_by_queue(topic)
                return

    def take(self, max_bytes: int) -> bytes:
        """Up to ``max_bytes`` (at least one message) of queued messages, in order; b"" if none."""
        out: list[bytes] = []
        sent: dict[str, int] = {}
        n = 0
        while self._q and (not out or n + len(self._q[0][0]) <= max_bytes):
            raw, topic = self._q.popleft()
            if topic is not None:
                self._data -= 1
                sent[topic] = sent.get(topic, 0) + 1
            out.append(raw)
            n += len(raw)
        if sent:
            self._tally.sent(sent)
        return b"".join(out)

    def __len__(self) -> int:
        return len(self._q)


class WsFrames:
    """Incremental parser of one direction of a WebSocket stream (RFC 6455 frames after the handshake).

    Yields ``(opcode, payload)`` for each complete message (fragments joined; control
    frames as they come). Masked frames (client → server) are unmasked. The Foxglove
    server negotiates no compression extension, so payloads are the protocol's own bytes.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._frag_op = 0
        self._frag: bytearray = bytearray()
        self._frag_raw: bytearray = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        """Add bytes; return the messages they completed."""
        return [(op, payload) for op, payload, _raw in self.feed_raw(data)]

    def feed_raw(self, data: bytes) -> list[tuple[int, bytes, bytes]]:
        """Add bytes; return ``(opcode, payload, raw)`` per completed message (``raw``: its frames' bytes)."""
        self._buf += data
        out: list[tuple[int, bytes, bytes]] = []
        pos = 0
        while True:
            frame = self._frame(pos)
            if frame is None:
                break
            end, fin, op, payload = frame
            raw = bytes(self._buf[pos:end])
            pos = end
            if op >= 0x8:  # control frames are never fragmented (and may come between fragments)
                out.append((op, payload, raw))
            elif op == 0:
                self._frag += payload
                self._frag_raw += raw
                if fin:
                    out.append((self._frag_op, bytes(self._frag), bytes(self._frag_raw)))
                    self._frag.clear()
                    self._frag_raw.clear()
            elif fin:
                out.append((op, payload, raw))
            else:
                self._frag_op, self._frag, self._frag_raw = op, bytearray(payload), bytearray(raw)
        del self._buf[:pos]  # once per feed: deleting per frame would copy the buffer per frame
        return out

    def _frame(self, start: int) -> tuple[int, bool, int, bytes] | None:
        b = self._buf
        if len(b) < start + 2:
            return None
        fin, op = bool(b[start] & 0x80), b[start] & 0x0F
        masked, n = bool(b[start + 1] & 0x80), b[start + 1] & 0x7F
        pos = start + 2
        if n == 126:
            if len(b) < pos + 2:
                return None
            n, pos = int.from_bytes(b[pos:pos + 2], "big"), pos + 2
        elif n == 127:
            if len(b) < pos + 8:
                return None
            n, pos = int.from_bytes(b[pos:pos + 8], "big"), pos + 8
        key = b""
        if masked:
            if len(b) < pos + 4:
                return None
            key, pos = bytes(b[pos:pos + 4]), pos + 4
        if len(b) < pos + n:
            return None
        payload = bytes(b[pos:pos + n])
        if masked:
            payload = bytes(x ^ key[i % 4] for i, x in enumerate(payload))
        return pos + n, fin, op, payload


#: The sample channel: its CDR messages start with the 4-byte encapsulation header, then ``seq`` (uint64 LE).
SAMPLE_TOPIC: Final = "/puncture/sample"


class ClientTally:
    """What one Foxglove client was sent, and what was dropped for it, read from the relayed bytes.

    Server → client: ``advertise`` (text) maps channel ids to topics; binary opcode 0x01
    (MessageData: subscription id u32 LE, log time u64, payload) is one data message.
    Client → server: ``subscribe`` (text) maps subscription ids to topics. Two kinds of drop:

    * ``queue_dropped``: data messages this relay's :class:`ClientQueue` dropped (the client
      read too slowly), by topic: exact.
    * ``sdk_dropped``: samples the SDK dropped before the relay read them (its own queue was
      full: the relay's thread was starved), seen as a forward jump of ``seq`` within one
      subscription, less the seqs the bridge itself never had (``upstream_gaps``); a jump
      back is a new run.

    Parameters
    ----------
    client_id
        1, 2, ... in connection order.
    upstream_gaps
        ``(last_seq, seq) -> n``: how many seqs strictly between the two the bridge never
        received from the rig (None: none).
    """

    def __init__(self, client_id: int, upstream_gaps: Callable[[int, int], int] | None = None) -> None:
        self.client_id = client_id
        self._upstream_gaps = upstream_gaps
        self._topics: dict[int, str] = {}
        self._subs: dict[int, str] = {}
        self._last_seq: dict[int, int] = {}
        self._received: dict[str, int] = {}
        self.delivered: dict[str, int] = {}
        self.queue_dropped: dict[str, int] = {}
        self.sdk_dropped = 0
        #: False once the client's connection has closed
        self.connected = True
        self._lock = threading.Lock()

    @property
    def dropped(self) -> int:
        """Samples (``/puncture/sample`` messages) this client was not sent, both kinds."""
        with self._lock:
            return self.sdk_dropped + self.queue_dropped.get(SAMPLE_TOPIC, 0)

    def from_server(self, op: int, payload: bytes) -> str | None:
        """A message the server sent; returns its topic if it is a data message (``"?"``: unknown)."""
        if op == 0x2 and payload[:1] == b"\x01" and len(payload) >= 13:
            sub = int.from_bytes(payload[1:5], "little")
            with self._lock:
                topic = self._subs.get(sub, "?")
                self._received[topic] = self._received.get(topic, 0) + 1
                if topic == SAMPLE_TOPIC and len(payload) >= 13 + 12:
                    self._check_seq(sub, int.from_bytes(payload[13 + 4:13 + 12], "little"))
            return topic
        if op == 0x1:
            msg = _json(payload)
            if msg.get("op") == "advertise":
                with self._lock:
                    for ch in msg.get("channels") or []:
                        if isinstance(ch, dict) and isinstance(ch.get("id"), int):
                            self._topics[ch["id"]] = str(ch.get("topic"))
        return None

    def _check_seq(self, sub: int, seq: int) -> None:
        last = self._last_seq.get(sub)
        if last is not None and seq > last + 1:
            missing = seq - last - 1
            if self._upstream_gaps is not None:
                missing -= min(missing, self._upstream_gaps(last, seq))
            self.sdk_dropped += missing
        self._last_seq[sub] = seq

    def from_client(self, op: int, payload: bytes) -> None:
        """A message the client sent."""
        if op != 0x1:
            return
        msg = _json(payload)
        if msg.get("op") != "subscribe":
            return
        with self._lock:
            for sub in msg.get("subscriptions") or []:
                cid = sub.get("channelId") if isinstance(sub, dict) else None
                topic = self._topics.get(cid) if isinstance(cid, int) else None
                if topic is not None and isinstance(sub.get("id"), int):
                    self._subs[sub["id"]] = topic

    def dropped_by_queue(self, topic: str) -> None:
        """The relay's queue dropped one data message of ``topic`` for this client."""
        with self._lock:
            self.queue_dropped[topic] = self.queue_dropped.get(topic, 0) + 1

    def sent(self, counts: dict[str, int]) -> None:
        """Data messages handed to the client's socket, by topic."""
        with self._lock:
            for topic, n in counts.items():
                self.delivered[topic] = self.delivered.get(topic, 0) + n

    def as_dict(self) -> dict[str, Any]:
        """``{"client", "connected", "delivered", "dropped", "queue_dropped", "sdk_dropped"}`` (by topic)."""
        with self._lock:
            return {"client": self.client_id, "connected": self.connected, "delivered": dict(self.delivered),
                    "dropped": self.sdk_dropped + self.queue_dropped.get(SAMPLE_TOPIC, 0),
                    "queue_dropped": dict(self.queue_dropped), "sdk_dropped": self.sdk_dropped}


def _json(payload: bytes) -> dict[str, Any]:
    import json

    try:
        msg = json.loads(payload)
    except ValueError:
        return {}
    return msg if isinstance(msg, dict) else {}

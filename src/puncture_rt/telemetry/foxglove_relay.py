"""Let clients of both Foxglove WebSocket subprotocol names reach the foxglove-sdk server.

foxglove-sdk (0.16 and later) accepts only the subprotocol ``foxglove.sdk.v1``. The
official JavaScript client ``@foxglove/ws-protocol`` (0.8), Lichtblick and Foxglove
Studio releases before the rename offer only ``foxglove.websocket.v1``, and get
HTTP 400. Foxglove states that the two names denote the same protocol (the rename
changed nothing on the wire), so this relay listens on the public port, and in the
opening handshake of a client that offers only ``foxglove.websocket.v1`` it asks the SDK
server (on a private loopback port) for ``foxglove.sdk.v1`` and answers the client with
the name it offered. ``Sec-WebSocket-Accept`` depends only on the client's key, so the
handshake stays valid. After the handshake, bytes are copied unchanged both ways.
"""

from __future__ import annotations

import asyncio
import re
import socket
import threading
from typing import Final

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

    Raises
    ------
    OSError
        The address cannot be bound (in use, not local, no permission).
    """

    def __init__(self, host: str, port: int) -> None:
        self._sock = socket.create_server((host, port), family=socket.AF_INET6 if ":" in host else socket.AF_INET)
        self.port = int(self._sock.getsockname()[1])
        self._upstream = 0
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Future[None] | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._main, name="foxglove-relay", daemon=True)
        self.connections = 0
        self.legacy_connections = 0

    def start(self, upstream_port: int) -> None:
        """Start relaying to the SDK server at ``127.0.0.1:upstream_port`` (a daemon thread)."""
        self._upstream = int(upstream_port)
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
        await asyncio.gather(_pipe(reader, up_w), _pipe(up_r, writer))


async def _pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    try:
        while data := await src.read(1 << 16):
            dst.write(data)
            await dst.drain()
    except (ConnectionError, OSError):
        pass
    finally:
        try:
            dst.close()
        except RuntimeError:  # event loop closing
            pass

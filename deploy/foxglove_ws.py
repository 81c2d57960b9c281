"""The live viewer's WebSocket port, for both Foxglove subprotocol names.

foxglove-sdk (0.30) serves only ``foxglove.sdk.v1`` (and ``foxglove.sdk.v1.1``): a client that
asks for ``foxglove.websocket.v1`` — ``@foxglove/ws-protocol``'s ``FoxgloveClient``,
Lichtblick, older Foxglove Studio builds — gets HTTP 400 from it. The two names are one
protocol (Foxglove renamed it; Lichtblick's and Flora's clients added the new name "alongside
the older one" because the messages are identical), so :class:`SubprotocolFront` listens on
the user's port and hands every connection to the SDK's server on a private loopback port,
byte for byte, after one rewrite of the handshake: a request that offers
``foxglove.websocket.v1`` and not ``foxglove.sdk.v1`` is forwarded offering
``foxglove.sdk.v1``, and the server's ``Sec-WebSocket-Protocol: foxglove.sdk.v1`` answer goes
back as ``foxglove.websocket.v1``. ``Sec-WebSocket-Accept`` depends only on the client's key,
so the handshake stays valid; everything after it is piped unchanged. A client offering
``foxglove.sdk.v1`` (Foxglove today) sees the SDK's server exactly as it is.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading

log = logging.getLogger("dynobs.viz")

SDK_PROTOCOL = "foxglove.sdk.v1"
LEGACY_PROTOCOL = "foxglove.websocket.v1"
_HEADER = b"sec-websocket-protocol:"
_MAX_HEAD = 64 * 1024


def _offered(head: bytes) -> list[str]:
    out: list[str] = []
    for line in head.split(b"\r\n")[1:]:
        if line.lower().startswith(_HEADER):
            out += [v.strip() for v in line[len(_HEADER):].decode("latin-1").split(",")]
    return out


def _replace_protocol(head: bytes, value: str) -> bytes:
    lines = [ln for ln in head.split(b"\r\n") if not ln.lower().startswith(_HEADER)]
    lines.insert(1, f"Sec-WebSocket-Protocol: {value}".encode())
    return b"\r\n".join(lines)


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """The handshake request head to forward, and whether the answer must be renamed back."""
    offered = _offered(head)
    if LEGACY_PROTOCOL in offered and SDK_PROTOCOL not in offered:
        return _replace_protocol(head, SDK_PROTOCOL), True
    return head, False


def rewrite_response(head: bytes) -> bytes:
    """The server's handshake answer with ``foxglove.sdk.v1`` named ``foxglove.websocket.v1``."""
    if SDK_PROTOCOL in _offered(head):
        return _replace_protocol(head, LEGACY_PROTOCOL)
    return head


def _read_head(sock: socket.socket) -> tuple[bytes, bytes] | None:
    """An HTTP head (without its blank line) and whatever followed it, or None."""
    buf = b""
    while b"\r\n\r\n" not in buf:
        chunk = sock.recv(4096)
        if not chunk or len(buf) > _MAX_HEAD:
            return None
        buf += chunk
    head, rest = buf.split(b"\r\n\r\n", 1)
    return head, rest


def _pipe(src: socket.socket, dst: socket.socket) -> None:
    try:
        while True:
            data = src.recv(65536)
            if not data:
                break
            dst.sendall(data)
    except OSError:
        pass
    finally:
        with contextlib.suppress(OSError):
            dst.shutdown(socket.SHUT_WR)


class SubprotocolFront:
    """Listens on `host`:`port` (0 = any free port: :attr:`port`) for the SDK's server on
    `host`:`backend_port` (settable later with :meth:`forward_to`, so the user's port is
    known to be free before the server starts); ``OSError`` if the port cannot be had."""

    def __init__(self, host: str, port: int, backend_port: int = 0) -> None:
        self._listener = socket.create_server((host, port))
        self._listener.settimeout(0.2)
        self.port: int = self._listener.getsockname()[1]
        self._backend = (host, backend_port)
        self._stop = threading.Event()
        self._open: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._accept, name="foxglove-front", daemon=True)
        self._thread.start()

    def forward_to(self, backend_port: int) -> None:
        self._backend = (self._backend[0], backend_port)

    def _accept(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _track(self, *socks: socket.socket) -> None:
        with self._lock:
            self._open.update(socks)

    def _serve(self, conn: socket.socket) -> None:
        back: socket.socket | None = None
        try:
            conn.settimeout(10.0)
            got = _read_head(conn)
            if got is None:
                return
            head, rest = got
            head, rename = rewrite_request(head)
            back = socket.create_connection(self._backend, timeout=10.0)
            self._track(conn, back)
            back.sendall(head + b"\r\n\r\n" + rest)
            answer = _read_head(back)
            if answer is None:
                return
            reply, more = answer
            conn.sendall((rewrite_response(reply) if rename else reply) + b"\r\n\r\n" + more)
            conn.settimeout(None)
            back.settimeout(None)
            upstream = threading.Thread(target=_pipe, args=(conn, back), daemon=True)
            upstream.start()
            _pipe(back, conn)
            upstream.join()
        except OSError as exc:
            log.debug("foxglove front: connection ended: %s", exc)
        finally:
            for s in (conn, back):
                if s is not None:
                    with contextlib.suppress(OSError):
                        s.close()
            with self._lock:
                self._open.discard(conn)
                if back is not None:
                    self._open.discard(back)

    def close(self) -> None:
        """Stop accepting and end every open connection."""
        self._stop.set()
        with contextlib.suppress(OSError):
            self._listener.close()
        with self._lock:
            for s in list(self._open):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)
        self._thread.join(timeout=2.0)

"""A viewer's client side for the tests: a minimal WebSocket client and line readers.

Shared by tests/deploy/test_viz.py (the dynobs viewer's own protocol) and
tests/deploy/test_foxglove_client.py (Foxglove's protocol beside the JavaScript client).
"""

from __future__ import annotations

import base64
import json
import os
import queue
import re
import socket
import struct
import threading
import time
from collections.abc import Iterator
from typing import Any


class WebSocket:
    """Just enough of RFC 6455 for a client: handshake, read frames, send masked text."""

    def __init__(self, port: int, protocol: str = "foxglove.sdk.v1") -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10.0)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {protocol}\r\n\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            self.buf += self._recv()
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        self.status = head.split(b"\r\n", 1)[0].decode()

    def _recv(self) -> bytes:
        chunk = self.sock.recv(65536)
        if not chunk:
            raise EOFError("server closed the connection")
        return chunk

    def _need(self, n: int) -> None:
        while len(self.buf) < n:
            self.buf += self._recv()

    def frames(self) -> Iterator[tuple[int, bytes]]:
        while True:
            self._need(2)
            n, off = self.buf[1] & 0x7F, 2
            if n == 126:
                self._need(4)
                n, off = struct.unpack(">H", self.buf[2:4])[0], 4
            elif n == 127:
                self._need(10)
                n, off = struct.unpack(">Q", self.buf[2:10])[0], 10
            self._need(off + n)
            opcode, payload = self.buf[0] & 0x0F, self.buf[off:off + n]
            self.buf = self.buf[off + n:]
            yield opcode, payload

    def send_text(self, text: str) -> None:
        data, mask = text.encode(), os.urandom(4)
        head = bytes([0x81])
        if len(data) < 126:
            head += bytes([0x80 | len(data)])
        else:
            head += bytes([0x80 | 126]) + struct.pack(">H", len(data))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def close(self) -> None:
        self.sock.close()


def next_json(frames: Iterator[tuple[int, bytes]], op: str) -> dict[str, Any]:
    for opcode, payload in frames:
        if opcode == 1:
            msg = json.loads(payload)
            if msg.get("op") == op:
                return dict(msg)
    raise AssertionError(f"no {op} frame")


def next_data(frames: Iterator[tuple[int, bytes]], subscription: int) -> bytes:
    for opcode, payload in frames:
        # messageData: op 0x01, u32 subscription id, u64 log time, then the message.
        if opcode == 2 and payload[0] == 1 and struct.unpack("<I", payload[1:5])[0] == subscription:
            return payload[13:]
    raise AssertionError("no message data")


def output_lines(proc: Any) -> queue.Queue[str]:
    out: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in proc.stdout:
            out.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return out


def wait_line(lines: queue.Queue[str], pattern: str, seen: list[str], timeout_s: float
               ) -> re.Match[str]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no line matching {pattern!r} in:\n{''.join(seen)}")

"""HTTP/1.1 over a bare socket, for the server-limit tests: what a client that sends slowly,
sends too much or sends garbage gets, with every wait bounded."""

from __future__ import annotations

import contextlib
import json
import socket
import time
from dataclasses import dataclass, field
from typing import Any

HOST = "127.0.0.1"


@dataclass
class Reply:
    """One response read off a socket (``status`` 0: the connection ended without one)."""

    status: int = 0
    headers: dict[str, str] = field(default_factory=dict)
    body: bytes = b""
    elapsed_s: float = 0.0
    closed: bool = False  # the server closed the connection after the reply (or instead)

    def json(self) -> Any:
        return json.loads(self.body)


def connect(port: int, timeout_s: float = 10.0) -> socket.socket:
    sock = socket.create_connection((HOST, port), timeout=timeout_s)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def head(method: str, path: str, *headers: str) -> bytes:
    """A request head: the request line, ``Host`` and ``headers`` (``Name: value``)."""
    lines = [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", *headers, "", ""]
    return "\r\n".join(lines).encode("latin-1")


def read_reply(sock: socket.socket, started: float | None = None, timeout_s: float = 15.0) -> Reply:
    """Read one response (status line, headers, a Content-Length body); ``status`` 0 if the
    connection ended (or was reset) before a whole head arrived."""
    started = time.monotonic() if started is None else started
    deadline = time.monotonic() + timeout_s
    data = b""
    reply = Reply()
    try:
        while b"\r\n\r\n" not in data:
            sock.settimeout(max(0.01, deadline - time.monotonic()))
            chunk = sock.recv(65536)
            if not chunk:
                reply.closed = True
                reply.elapsed_s = time.monotonic() - started
                return reply
            data += chunk
        raw_head, _, rest = data.partition(b"\r\n\r\n")
        status_line, *header_lines = raw_head.decode("latin-1").split("\r\n")
        reply.status = int(status_line.split()[1])
        for line in header_lines:
            name, _, value = line.partition(":")
            reply.headers[name.strip().lower()] = value.strip()
        length = int(reply.headers.get("content-length", "0"))
        while len(rest) < length:
            sock.settimeout(max(0.01, deadline - time.monotonic()))
            chunk = sock.recv(65536)
            if not chunk:
                break
            rest += chunk
        reply.body = rest[:length]
    except ConnectionResetError:
        reply.closed = True
    reply.elapsed_s = time.monotonic() - started
    return reply


def wait_closed(sock: socket.socket, timeout_s: float) -> float | None:
    """Seconds until the server closes ``sock`` (reading and dropping what it sends), or None
    if it is still open after ``timeout_s``."""
    started = time.monotonic()
    deadline = started + timeout_s
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            if not sock.recv(65536):
                return time.monotonic() - started
        except TimeoutError:
            return None
        except ConnectionResetError:
            return time.monotonic() - started
    return None


def exchange(port: int, data: bytes, timeout_s: float = 15.0) -> Reply:
    """Send ``data`` on a new connection and read one response."""
    with connect(port, timeout_s) as sock:
        started = time.monotonic()
        # the server may answer and close before it has read everything
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            sock.sendall(data)
        return read_reply(sock, started, timeout_s)

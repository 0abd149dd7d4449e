"""What the proxy of the documented deployment enforces (deploy/haproxy/haproxy.cfg; decision
0035), over real sockets against HAProxy started as a process in front of a real
``bodycomp serve``: a request line and headers over 16 KiB refused even when they arrive in
one read (400), a head sent slowly or not at all (408, or closed) within its time limit, slow
clients that cannot take the server's connection slots, and the health check on /readyz
(a server that stops answering is taken out, and clients get a 503 problem document).

The time limit is shortened through the variable the file reads (10 s in the file); every
other value is the file's. Skipped without the haproxy binary, failed then in CI.
"""

from __future__ import annotations

import contextlib
import re
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.reliability import rawhttp
from tests.reliability.harness import Server, create_token
from tests.reliability.proxy import CONFIG, Proxy, haproxy_command
from tests.support import PROBLEM_JSON

HEAD_TIMEOUT_S = 1.5
# how late a timeout may fire on a loaded machine (two cores shared with other work)
SLACK_S = 3.0


class Served:
    def __init__(self, server: Server, proxy: Proxy, token: str) -> None:
        self.server, self.proxy, self.token = server, proxy, token

    @property
    def port(self) -> int:
        return self.proxy.port


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    haproxy_command()  # skips (or fails in CI) before a server is started
    workdir = tmp_path_factory.mktemp("proxy")
    url = f"sqlite:///{workdir / 'bodycomp.db'}"
    token = create_token(url, workdir, "clinician", "dr-proxy")
    with (
        Server(url, workdir) as server,
        Proxy(server.port, workdir, head_timeout=f"{HEAD_TIMEOUT_S * 1000:.0f}ms") as proxy,
    ):
        yield Served(server, proxy, token)


def _marked_lines(server: Server, marker: str) -> list[str]:
    time.sleep(0.3)  # the log lines are written after the responses
    return [line for line in server.log_text().splitlines() if marker in line]


# the file itself


def test_the_file_sets_the_limits_the_docs_state() -> None:
    text = CONFIG.read_text()
    assert re.search(r'timeout http-request "\$\{BODYCOMP_PROXY_HEAD_TIMEOUT-10s\}"', text)
    assert "tune.bufsize 17408" in text  # less the rewrite reserve: 16 KiB heads
    assert "tune.maxrewrite 1024" in text
    assert "option http-buffer-request" in text
    assert "option httpchk GET /readyz" in text
    for code in (400, 408, 502, 503, 504):
        assert f"errorfile {code} errors/{code}.http" in text
        document = (CONFIG.parent / "errors" / f"{code}.http").read_bytes()
        head, _, body = document.partition(b"\r\n\r\n")
        assert head.startswith(f"HTTP/1.1 {code} ".encode())
        assert f"Content-Length: {len(body)}".encode() in head
        assert b"Content-Type: application/problem+json" in head


# the request head's size


def test_an_8_kib_header_is_served_through_the_proxy(served: Served) -> None:
    big = "X-Padding: " + "a" * 8192
    with rawhttp.connect(served.port) as sock:
        sock.sendall(rawhttp.head("GET", "/healthz", big))
        first = rawhttp.read_reply(sock)
        sock.sendall(rawhttp.head("GET", "/healthz", big))
        second = rawhttp.read_reply(sock)
    assert (first.status, second.status) == (200, 200)
    assert first.json() == {"status": "ok"}


@pytest.mark.parametrize("size", [17 * 1024, 50 * 1024])
def test_a_head_over_16_kib_in_one_read_never_reaches_the_server(served: Served, size: int) -> None:
    # bodycomp serve alone parses a head that arrives whole in one read whatever its size;
    # the proxy refuses it
    marker = f"m{time.monotonic_ns()}"
    request = rawhttp.head(
        "GET", f"/healthz?{marker}", f"X-Request-ID: {marker}", "X-A: " + "a" * size
    )
    reply = rawhttp.exchange(served.port, request)
    assert reply.status == 400, reply
    assert reply.headers["connection"] == "close"
    assert _marked_lines(served.server, marker) == []


@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_a_large_head_after_a_body_in_the_same_read_is_refused(
    served: Served, framing: str
) -> None:
    auth = f"Authorization: Bearer {served.token}"
    if framing == "chunked":
        first = rawhttp.head("GET", "/v1/subjects", auth, "Transfer-Encoding: chunked")
        body = b"5\r\nhello\r\n0\r\n\r\n"
    else:
        first, body = rawhttp.head("GET", "/v1/subjects", auth, "Content-Length: 5"), b"hello"
    marker = f"m{time.monotonic_ns()}"
    second = rawhttp.head("GET", "/healthz", f"X-Request-ID: {marker}", "X-A: " + "a" * 50 * 1024)
    with rawhttp.connect(served.port) as sock:
        sock.sendall(first)
        time.sleep(0.3)
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            sock.sendall(body + second)
        replies = [rawhttp.read_reply(sock)]
        if replies[0].status == 200:
            replies.append(rawhttp.read_reply(sock))
    # the first answered (or not: the refusal may come first); the second refused or reset
    assert [r.status for r in replies] in ([200, 400], [400], [200, 0]), replies
    assert _marked_lines(served.server, marker) == []


def test_chunk_extensions_over_the_buffer_in_one_read_are_refused(served: Served) -> None:
    marker = f"m{time.monotonic_ns()}"
    request = rawhttp.head(
        "POST",
        "/v1/forecast",
        "Transfer-Encoding: chunked",
        f"Authorization: Bearer {served.token}",
        f"X-Request-ID: {marker}",
    )
    body = b"2;" + b"x" * (64 * 1024) + b"\r\n{}\r\n0\r\n\r\n"
    reply = rawhttp.exchange(served.port, request + body)
    assert reply.status in (400, 0), reply
    assert _marked_lines(served.server, marker) == []


# the request head's time


def test_a_head_sent_slowly_is_a_408_within_the_timeout(served: Served) -> None:
    with rawhttp.connect(served.port) as sock:
        started = time.monotonic()
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        sent = 0
        sock.settimeout(0.25)
        data = b""
        while time.monotonic() - started < HEAD_TIMEOUT_S + SLACK_S:
            try:
                sock.sendall(f"X-Slow-{sent}: a\r\n".encode())  # never the blank line
                sent += 1
            except (BrokenPipeError, ConnectionResetError):
                break
            try:
                chunk = sock.recv(65536)
                data += chunk
                if not chunk or b"\r\n\r\n" in data:
                    break
            except TimeoutError:
                pass
        elapsed = time.monotonic() - started
    assert data.startswith(b"HTTP/1.1 408 "), data[:200]
    assert HEAD_TIMEOUT_S - 0.1 <= elapsed <= HEAD_TIMEOUT_S + SLACK_S, elapsed
    assert sent >= 3  # the head kept arriving, slowly: the clock is not an idle timeout


def test_the_next_head_on_a_kept_connection_has_the_same_clock(served: Served) -> None:
    with rawhttp.connect(served.port) as sock:
        sock.sendall(rawhttp.head("GET", "/healthz"))
        assert rawhttp.read_reply(sock).status == 200
        started = time.monotonic()
        sock.sendall(b"GET /healthz HTTP/1.1\r\n")  # and never the rest
        reply = rawhttp.read_reply(sock, started, timeout_s=HEAD_TIMEOUT_S + SLACK_S)
    assert reply.status in (408, 0), reply  # 408, or closed
    assert reply.elapsed_s <= HEAD_TIMEOUT_S + SLACK_S


def test_a_connection_that_sends_nothing_is_closed_within_the_timeout(served: Served) -> None:
    with rawhttp.connect(served.port) as sock:
        closed_after = rawhttp.wait_closed(sock, HEAD_TIMEOUT_S + SLACK_S)
    assert closed_after is not None, "the idle connection was still open"
    assert HEAD_TIMEOUT_S - 0.1 <= closed_after <= HEAD_TIMEOUT_S + SLACK_S


def test_a_small_body_sent_slowly_is_a_408_problem_from_the_proxy(served: Served) -> None:
    # the proxy waits for the body (it fits its buffer) within the same time limit: the
    # server never sees the request
    marker = f"m{time.monotonic_ns()}"
    request = rawhttp.head(
        "POST",
        "/v1/forecast",
        "Content-Type: application/json",
        "Content-Length: 400",
        f"Authorization: Bearer {served.token}",
        f"X-Request-ID: {marker}",
    )
    with rawhttp.connect(served.port) as sock:
        started = time.monotonic()
        sock.sendall(request + b"{")
        data = b""
        sock.settimeout(0.25)
        while time.monotonic() - started < HEAD_TIMEOUT_S + SLACK_S:
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                sock.sendall(b" ")
            try:
                chunk = sock.recv(65536)
                data += chunk
                if not chunk or b"}" in data:
                    break
            except TimeoutError:
                pass
        elapsed = time.monotonic() - started
    assert data.startswith(b"HTTP/1.1 408 "), data[:200]
    assert PROBLEM_JSON.encode() in data
    assert b"/problems/request-timeout" in data
    assert elapsed <= HEAD_TIMEOUT_S + SLACK_S, elapsed
    assert _marked_lines(served.server, marker) == []


# slow clients


def _slow_heads(port: int, count: int) -> list[socket.socket]:
    held = []
    for _ in range(count):
        sock = rawhttp.connect(port)
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never finished
        held.append(sock)
    return held


def test_slow_clients_take_the_servers_slots_alone_but_not_behind_the_proxy(
    tmp_path: Path,
) -> None:
    # 16 connections sending their heads slowly against a server whose workers serve 8 at a
    # time: alone, every other client gets 503; behind the proxy, 200, since the proxy
    # holds them and forwards whole requests only
    haproxy_command()
    url = f"sqlite:///{tmp_path / 'bodycomp.db'}"
    settings = {"APP_MAX_CONNECTIONS": "8"}
    with Server(url, tmp_path, settings=settings) as server, Proxy(server.port, tmp_path) as proxy:
        time.sleep(0.5)  # the readiness probes' connections are gone
        for port, expected in ((server.port, 503), (proxy.port, 200)):
            held = _slow_heads(port, 16)
            try:
                time.sleep(0.3)
                statuses = [
                    rawhttp.exchange(port, rawhttp.head("GET", "/healthz")).status for _ in range(5)
                ]
            finally:
                for sock in held:
                    sock.close()
            assert statuses == [expected] * 5, (port, statuses)
            time.sleep(0.5)  # the held connections are gone


# health checks


def test_a_server_that_is_gone_is_taken_out_and_clients_get_a_503_problem(
    tmp_path: Path,
) -> None:
    haproxy_command()
    url = f"sqlite:///{tmp_path / 'bodycomp.db'}"
    server = Server(url, tmp_path)
    server.start()
    try:
        with Proxy(server.port, tmp_path) as proxy:
            assert rawhttp.exchange(proxy.port, rawhttp.head("GET", "/healthz")).status == 200
            server.stop()
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and "is DOWN" not in proxy.log_text():
                time.sleep(0.2)
            assert "is DOWN" in proxy.log_text()
            reply = rawhttp.exchange(proxy.port, rawhttp.head("GET", "/v1/subjects"))
            assert reply.status == 503, reply
            assert reply.headers["content-type"].startswith(PROBLEM_JSON)
            assert reply.json()["type"] == "/problems/not-ready"
            assert reply.headers["retry-after"] == "1"
            server.start()  # the same port: the health check puts it back
            proxy.wait_ready()
    finally:
        server.stop()

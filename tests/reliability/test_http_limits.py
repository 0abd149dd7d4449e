"""What ``bodycomp serve`` alone enforces with stock uvicorn's settings (decisions 0021 and
0035), over real sockets: the h11 parser's bound on a request head (400 once more than
16 KiB of an unfinished head is buffered: the server does not grow), an idle kept-alive
connection closed after APP_KEEP_ALIVE_S, the body's time (408, the application's), the
per-worker connection cap (503), malformed HTTP (400); and one access line per request, the
application's, with no query string (issue 20). What uvicorn does not bound (a head's time, a
whole head over 16 KiB in one read, slow clients) is the proxy's:
tests/reliability/test_proxy_limits.py."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.reliability import rawhttp
from tests.reliability.harness import Server, create_token
from tests.support import PROBLEM_JSON

KEEP_ALIVE_S = 1
BODY_TIMEOUT_S = 1.5
# how late a timeout may fire on a loaded machine (two cores shared with other work)
SLACK_S = 3.0


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    workdir = tmp_path_factory.mktemp("limits")
    settings = {
        "APP_KEEP_ALIVE_S": str(KEEP_ALIVE_S),
        "APP_BODY_TIMEOUT_S": str(BODY_TIMEOUT_S),
    }
    with Server(f"sqlite:///{workdir / 'bodycomp.db'}", workdir, settings=settings) as served:
        yield served


def _assert_problem(reply: rawhttp.Reply, status: int, type_: str) -> dict[str, object]:
    assert reply.status == status, reply
    assert reply.headers["content-type"].startswith(PROBLEM_JSON), reply.headers
    assert reply.headers["connection"] == "close"
    body = reply.json()
    assert (body["type"], body["status"]) == (type_, status)
    assert body["title"]
    assert body["detail"]
    assert body["request_id"] == reply.headers["x-request-id"]
    assert reply.headers["x-content-type-options"] == "nosniff"
    return dict(body)


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


# the request head's size


def test_an_8_kib_header_is_served_and_the_connection_kept(server: Server) -> None:
    big = "X-Padding: " + "a" * 8192
    with rawhttp.connect(server.port) as sock:
        sock.sendall(rawhttp.head("GET", "/healthz", big))
        first = rawhttp.read_reply(sock)
        time.sleep(0.5)  # idle, well inside the keep-alive and head timeouts
        sock.sendall(rawhttp.head("GET", "/healthz", big))
        second = rawhttp.read_reply(sock)
    assert (first.status, second.status) == (200, 200)
    assert first.json() == {"status": "ok"}


def _sent_in_pieces(port: int, data: bytes, piece: int = 1024) -> rawhttp.Reply:
    """``data`` sent in writes of ``piece`` bytes, then one response read. h11 refuses a head
    when more than 16 KiB of it is buffered and it is still incomplete: a head that arrives
    whole in one read is parsed whatever its size (the proxy holds that to 16 KiB)."""
    with rawhttp.connect(port) as sock:
        started = time.monotonic()
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            for start in range(0, len(data), piece):
                sock.sendall(data[start : start + piece])
                time.sleep(0.005)
        return rawhttp.read_reply(sock, started)


def _assert_refused_by_uvicorn(reply: rawhttp.Reply, status: int = 400) -> None:
    # uvicorn's own answer: plain text, and the connection closed
    assert reply.status == status, reply
    assert reply.headers["connection"] == "close"
    assert reply.headers["content-type"].startswith("text/plain")


def test_a_20_kib_header_read_in_pieces_is_a_400(server: Server) -> None:
    reply = _sent_in_pieces(server.port, rawhttp.head("GET", "/healthz", "X-A: " + "a" * 20480))
    _assert_refused_by_uvicorn(reply)


def test_many_headers_adding_up_past_the_limit_are_a_400(server: Server) -> None:
    headers = [f"X-H{i}: {'b' * 100}" for i in range(200)]  # 200 x about 108 bytes
    reply = _sent_in_pieces(server.port, rawhttp.head("GET", "/healthz", *headers))
    _assert_refused_by_uvicorn(reply)


def test_huge_headers_on_many_connections_do_not_grow_the_server(server: Server) -> None:
    # the attack of issue 21: 20 connections each sending a 50 MiB header grew the workers by
    # more than 500 MB; h11 refuses a head once more than 16 KiB of it is buffered
    assert server.process is not None
    before = _rss_kib(server.process.pid)
    payload = rawhttp.head("GET", "/healthz", "X-A: " + "a" * (8 * 1024 * 1024))
    replies: list[rawhttp.Reply] = []

    def attack() -> None:
        replies.append(rawhttp.exchange(server.port, payload, timeout_s=30))

    threads = [threading.Thread(target=attack) for _ in range(20)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    after = _rss_kib(server.process.pid)
    assert [r.status for r in replies].count(400) >= 18, [r.status for r in replies]
    assert {r.status for r in replies} <= {400, 0}  # 0: reset while still sending
    assert after - before < 40 * 1024, (before, after)


# keep-alive


def test_an_idle_kept_alive_connection_is_closed_after_the_keep_alive_time(
    server: Server,
) -> None:
    with rawhttp.connect(server.port) as sock:
        sock.sendall(rawhttp.head("GET", "/healthz"))
        assert rawhttp.read_reply(sock).status == 200
        closed_after = rawhttp.wait_closed(sock, KEEP_ALIVE_S + SLACK_S)
    assert closed_after is not None, "the idle connection was still open"
    assert KEEP_ALIVE_S - 0.1 <= closed_after <= KEEP_ALIVE_S + SLACK_S


# the body's time


def test_a_body_sent_slowly_is_a_408_within_the_timeout(server: Server) -> None:
    # an authenticated caller's body: an anonymous one is refused before it is read
    token = create_token(server.database_url, server.workdir, "clinician", "dr-slow")
    request = rawhttp.head(
        "POST",
        "/v1/forecast",
        "Content-Type: application/json",
        "Content-Length: 400",
        f"Authorization: Bearer {token}",
    )
    with rawhttp.connect(server.port) as sock:
        started = time.monotonic()
        sock.sendall(request + b"{")
        sock.settimeout(0.25)
        data = b""
        while time.monotonic() - started < BODY_TIMEOUT_S + SLACK_S:
            try:
                sock.sendall(b" ")  # one byte every quarter second: never 400 in time
            except (BrokenPipeError, ConnectionResetError):
                break
            try:
                data += sock.recv(65536)
                if b"}" in data:
                    break
            except TimeoutError:
                pass
        elapsed = time.monotonic() - started
    assert data.startswith(b"HTTP/1.1 408 "), data[:200]
    body = json.loads(data.partition(b"\r\n\r\n")[2])
    assert (body["type"], body["instance"]) == ("/problems/request-timeout", "/v1/forecast")
    assert BODY_TIMEOUT_S - 0.1 <= elapsed <= BODY_TIMEOUT_S + SLACK_S, elapsed


# malformed HTTP


@pytest.mark.parametrize(
    "request_bytes",
    [
        b"GARBAGE\r\n\r\n",
        b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nNo colon here\r\n\r\n",
        b"POST /v1/forecast HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: x\r\n\r\n",
        b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Nul: a\x00b\r\n\r\n",
    ],
    ids=["no-request-line", "header-without-colon", "bad-content-length", "nul-in-header"],
)
def test_malformed_http_is_a_400(server: Server, request_bytes: bytes) -> None:
    _assert_refused_by_uvicorn(rawhttp.exchange(server.port, request_bytes))


# the access log


def test_one_access_line_per_request_and_no_query_string(server: Server) -> None:
    marker = f"q{uuid.uuid4().hex}"
    sent = {
        f"{marker}-ok": ("GET", f"/healthz?token={marker}", 200),
        f"{marker}-401": ("GET", f"/v1/subjects?external_id={marker}", 401),
        f"{marker}-404": ("GET", f"/v1/nothing?note={marker}", 404),
    }
    for request_id, (method, path, status) in sent.items():
        reply = rawhttp.exchange(
            server.port, rawhttp.head(method, path, f"X-Request-ID: {request_id}")
        )
        assert reply.status == status
    refused = _sent_in_pieces(
        server.port, rawhttp.head("GET", f"/?q={marker}", "X-A: " + "a" * 20000)
    )
    assert refused.status == 400
    time.sleep(0.3)  # the log lines are written after the responses
    lines = server.log_text().splitlines()
    assert not [line for line in lines if marker in line and not line.startswith("{")], (
        "a line that is not the application's JSON line names the requests"
    )
    for request_id, (method, path, status) in sent.items():
        mine = [json.loads(line) for line in lines if request_id in line]
        assert len(mine) == 1, mine
        assert (mine[0]["method"], mine[0]["status"]) == (method, status)
        assert mine[0]["path"] == path.partition("?")[0]
    assert not [line for line in lines if f"={marker}" in line], "a query string was logged"
    # uvicorn's refusal never reached the application: its one line is uvicorn's warning
    assert "Invalid HTTP request received." in server.log_text()
    assert not [line for line in lines if '" 200' in line or 'HTTP/1.1" ' in line]


# the per-worker connection cap


def test_requests_beyond_the_connection_cap_get_503_until_connections_close(
    tmp_path: Path,
) -> None:
    # uvicorn's limit_concurrency counts the open connections, this one included: with a cap
    # of 4, a request is served while 3 connections are open, refused on the 4th
    cap = 4
    settings = {"APP_MAX_CONNECTIONS": str(cap)}
    with Server(f"sqlite:///{tmp_path / 'bodycomp.db'}", tmp_path, settings=settings) as server:
        time.sleep(0.5)  # the readiness probe's connection is gone
        held: list[socket.socket] = []
        try:
            for _ in range(cap - 2):  # connections whose heads have not arrived yet
                sock = rawhttp.connect(server.port)
                sock.sendall(b"GET /healthz HTTP/1.1\r\n")
                held.append(sock)
            last = rawhttp.connect(server.port)  # the third open connection is served
            held.append(last)
            last.sendall(rawhttp.head("GET", "/healthz"))
            assert rawhttp.read_reply(last).status == 200
            beyond = rawhttp.exchange(server.port, rawhttp.head("GET", "/healthz"))
            _assert_refused_by_uvicorn(beyond, 503)
        finally:
            for sock in held:
                sock.close()
        deadline = time.monotonic() + 10
        status = 0
        while time.monotonic() < deadline and status != 200:
            time.sleep(0.2)
            status = rawhttp.exchange(server.port, rawhttp.head("GET", "/healthz")).status
        assert status == 200

"""The attacks of issue 28 over real sockets against a real ``bodycomp serve`` (stock uvicorn,
decision 0035): chunked trailer fields (never headers, bounded: 400 once more than 16 KiB of
them is buffered), chunk extensions and a request head after the previous request's body
held to the same bound (the proxy refuses them even in one read: test_proxy_limits.py),
anonymous slow bodies (refused before they are read, so they cannot hold the connection
cap), a NUL in a dashboard path (404) and control characters in the log (escaped), and
``/metrics`` behind its token.

They test behaviour only, so that they keep passing against whatever serves the application.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import re
import select
import socket
import time
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.logs import EscapeControlCharacters
from tests.reliability import rawhttp
from tests.reliability.harness import Server, create_token
from tests.support import PROBLEM_JSON, subject_payload, today

METRICS_TOKEN = "metrics-scraper-secret-0123456789"
# what the attacks measured (pytest -o log_cli=true --log-cli-level=INFO shows them)
figures = logging.getLogger("bodycomp.tests.attacks")


class Served:
    def __init__(self, server: Server, token: str, subject_id: str) -> None:
        self.server, self.token, self.subject_id = server, token, subject_id

    @property
    def port(self) -> int:
        return self.server.port


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    workdir = tmp_path_factory.mktemp("attacks")
    url = f"sqlite:///{workdir / 'bodycomp.db'}"
    token = create_token(url, workdir, "clinician", "dr-attacks")
    settings = {"APP_BODY_TIMEOUT_S": "3", "APP_METRICS_TOKEN": METRICS_TOKEN}
    with Server(url, workdir, settings=settings) as server:
        with httpx.Client(base_url=server.base_url, timeout=30) as client:
            created = client.post(
                "/v1/subjects",
                json=subject_payload(),
                headers={"Authorization": f"Bearer {token}"},
            )
            assert created.status_code == 201, created.text
        yield Served(server, token, created.json()["id"])


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def _chunked(method: str, path: str, body: bytes, *headers: str) -> bytes:
    """A chunked request's head and its body in one chunk, up to the last chunk's line (the
    trailer section, and its blank line, are the caller's)."""
    head = rawhttp.head(method, path, "Transfer-Encoding: chunked", *headers)
    return head + f"{len(body):x}\r\n".encode() + body + b"\r\n0\r\n"


def _days_body() -> bytes:
    day = (today() - timedelta(days=2)).isoformat()
    return json.dumps({"days": [{"date": day, "weight_kg": 99.5}]}).encode()


def _problem(reply: rawhttp.Reply, status: int, type_: str) -> dict[str, Any]:
    assert reply.status == status, reply
    assert reply.headers["content-type"].startswith(PROBLEM_JSON), reply.headers
    body: dict[str, Any] = reply.json()
    assert (body["status"], body["type"]) == (status, type_)
    assert body["request_id"] == reply.headers["x-request-id"]
    return body


def _send_in_pieces(sock: socket.socket, data: bytes, piece: int = 1024) -> None:
    """``data`` in writes of ``piece`` bytes: h11 refuses what is still unfinished once more
    than 16 KiB of it is buffered (a whole event in one read is parsed whatever its size)."""
    with contextlib.suppress(BrokenPipeError, ConnectionResetError):
        for start in range(0, len(data), piece):
            sock.sendall(data[start : start + piece])
            time.sleep(0.005)


def _in_pieces(port: int, head: bytes, rest: bytes) -> rawhttp.Reply:
    with rawhttp.connect(port) as sock:
        started = time.monotonic()
        sock.sendall(head)
        _send_in_pieces(sock, rest)
        return rawhttp.read_reply(sock, started)


def _refused_by_uvicorn(reply: rawhttp.Reply) -> None:
    # uvicorn's own 400: plain text, and the connection closed
    assert reply.status == 400, reply
    assert reply.headers["connection"] == "close"
    assert reply.headers["content-type"].startswith("text/plain")


# chunked trailers (item 1)


def test_a_trailer_authorization_does_not_authenticate(served: Served) -> None:
    request = _chunked(
        "POST",
        f"/v1/subjects/{served.subject_id}/days",
        _days_body(),
        "Content-Type: application/json",
    )
    trailer = f"Authorization: Bearer {served.token}\r\n\r\n".encode()
    reply = rawhttp.exchange(served.port, request + trailer)
    _problem(reply, 401, "/problems/unauthorized")


def test_trailer_fields_are_not_request_headers(served: Served) -> None:
    # an Idempotency-Key with a space is a 422 in the head; as a trailer it is dropped
    request = _chunked(
        "POST",
        f"/v1/subjects/{served.subject_id}/days",
        _days_body(),
        "Content-Type: application/json",
        f"Authorization: Bearer {served.token}",
    )
    reply = rawhttp.exchange(served.port, request + b"Idempotency-Key: not valid\r\n\r\n")
    assert reply.status == 200, reply
    assert "idempotent-replayed" not in reply.headers
    in_head = rawhttp.head(
        "POST",
        f"/v1/subjects/{served.subject_id}/days",
        "Content-Type: application/json",
        f"Authorization: Bearer {served.token}",
        "Idempotency-Key: not valid",
        f"Content-Length: {len(_days_body())}",
    )
    assert rawhttp.exchange(served.port, in_head + _days_body()).status == 422


def test_a_trailer_flood_is_a_400_and_does_not_grow_the_server(served: Served) -> None:
    # issue 28: 117 MB of trailer lines in 4.5 s grew a worker from 289 MB to 1,897 MB
    assert served.server.process is not None
    pid = served.server.process.pid
    before = _rss_kib(pid)
    request = _chunked("POST", "/v1/forecast", b"{}", f"Authorization: Bearer {served.token}")
    block = b"X-T: y\r\n" * 8192  # 64 KiB
    sent = 0
    with rawhttp.connect(served.port) as sock:
        started = time.monotonic()
        try:
            sock.sendall(request)
            # send until the server answers (it keeps reading for a while after its answer)
            while sent < 256 * 1024 * 1024 and not select.select([sock], [], [], 0)[0]:
                sock.sendall(block)
                sent += len(block)
        except (BrokenPipeError, ConnectionResetError):
            pass
        reply = rawhttp.read_reply(sock, started)
    after = _rss_kib(pid)
    figures.info(
        "trailer flood: %.1f MiB sent, worker RSS %d -> %d KiB", sent / 2**20, before, after
    )
    _refused_by_uvicorn(reply)
    # what the socket buffers hold, not the 117 MB the server read before
    assert sent < 16 * 1024 * 1024, f"the server read {sent} bytes of trailers"
    assert after - before < 16 * 1024, (before, after)


def test_chunk_extensions_are_held_to_the_same_limit(served: Served) -> None:
    request = rawhttp.head(
        "POST",
        "/v1/forecast",
        "Transfer-Encoding: chunked",
        f"Authorization: Bearer {served.token}",
    )
    body = b"2;" + b"x" * (64 * 1024) + b"\r\n{}\r\n0\r\n\r\n"
    _refused_by_uvicorn(_in_pieces(served.port, request, body))


def test_a_small_trailer_section_is_served(served: Served) -> None:
    request = _chunked(
        "POST",
        f"/v1/subjects/{served.subject_id}/days",
        _days_body(),
        "Content-Type: application/json",
        f"Authorization: Bearer {served.token}",
    )
    reply = rawhttp.exchange(served.port, request + b"X-Checksum: abc\r\n\r\n")
    assert reply.status == 200, reply


# the head limit in every read (item 1)


@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_a_large_head_after_a_body_is_refused(served: Served, framing: str) -> None:
    # an authenticated request, so that its body is read and the connection kept; then the
    # body and a 50 KiB head
    auth = f"Authorization: Bearer {served.token}"
    if framing == "chunked":
        first = rawhttp.head("GET", "/v1/subjects", auth, "Transfer-Encoding: chunked")
        body = b"5\r\nhello\r\n0\r\n\r\n"
    else:
        first, body = rawhttp.head("GET", "/v1/subjects", auth, "Content-Length: 5"), b"hello"
    second = rawhttp.head("GET", "/healthz", "X-A: " + "a" * (50 * 1024))
    with rawhttp.connect(served.port) as sock:
        sock.sendall(first)
        time.sleep(0.3)  # the head is read alone; then the body and the next head
        _send_in_pieces(sock, body + second)
        replies = [rawhttp.read_reply(sock)]
        if replies[0].status == 200:
            replies.append(rawhttp.read_reply(sock))
    # the first request is answered, or superseded by the refusal; the second is refused, or
    # its connection reset while the client still sends (0)
    assert [r.status for r in replies] in ([200, 400], [400], [200, 0]), replies
    if replies[-1].status:
        _refused_by_uvicorn(replies[-1])


def test_pipelined_small_heads_are_all_served(served: Served) -> None:
    one = rawhttp.head("GET", "/healthz", "X-A: " + "a" * 6000)
    with rawhttp.connect(served.port) as sock:
        sock.sendall(one * 5)  # 30 KiB of heads in one write, each within the limit
        # the answers may come in one read: count their status lines
        received = b""
        deadline = time.monotonic() + 15
        while received.count(b"HTTP/1.1 ") < 5 and time.monotonic() < deadline:
            sock.settimeout(max(0.01, deadline - time.monotonic()))
            chunk = sock.recv(65536)
            if not chunk:
                break
            received += chunk
    statuses = re.findall(rb"HTTP/1\.1 (\d{3}) ", received)
    assert statuses == [b"200"] * 5, received[:400]


# anonymous slow bodies (item 3)


def _slow_body(port: int, *headers: str, path: str = "/v1/forecast") -> socket.socket:
    sock = rawhttp.connect(port)
    sock.sendall(
        rawhttp.head(
            "POST",
            path,
            "Content-Type: application/json",
            "Content-Length: 1000",
            *headers,
        )
        + b"{"
    )
    return sock


@pytest.mark.parametrize(
    "credentials",
    [(), ("Authorization: Bearer bct_not-a-token",), ("Authorization: Basic dXNlcjpwYXNz",)],
    ids=["none", "unknown-token", "not-bearer"],
)
def test_an_anonymous_body_is_refused_before_it_is_read(
    served: Served, credentials: tuple[str, ...]
) -> None:
    with _slow_body(served.port, *credentials) as sock:
        started = time.monotonic()
        reply = rawhttp.read_reply(sock, started, timeout_s=10)
        closed = rawhttp.wait_closed(sock, 5)
    _problem(reply, 401, "/problems/unauthorized")
    assert reply.elapsed_s < 2.0, reply.elapsed_s  # not the 3 s body timeout
    assert reply.headers["connection"] == "close"
    assert closed is not None


def test_a_body_outside_the_api_is_never_read(served: Served) -> None:
    # no route outside /v1/ takes a body: the answer does not wait for it, and the connection
    # closes after it
    with rawhttp.connect(served.port) as sock:
        sock.sendall(rawhttp.head("POST", "/healthz", "Content-Length: 1000") + b"{")
        started = time.monotonic()
        reply = rawhttp.read_reply(sock, started, timeout_s=10)
        closed = rawhttp.wait_closed(sock, 5)
    _problem(reply, 405, "/problems/method-not-allowed")
    assert reply.elapsed_s < 2.0, reply.elapsed_s  # not the 3 s body timeout
    assert reply.headers["connection"] == "close"
    assert closed is not None


@pytest.mark.parametrize("path", ["/v1/forecast", "/healthz"])
def test_slow_anonymous_bodies_do_not_hold_the_connection_cap(tmp_path: Path, path: str) -> None:
    # issue 28: heads with Content-Length: 1000 and a byte every 2 s filled the cap, and every
    # legitimate request got 503
    cap = 8
    url = f"sqlite:///{tmp_path / 'bodycomp.db'}"
    token = create_token(url, tmp_path, "clinician", "dr-cap")
    settings = {"APP_MAX_CONNECTIONS": str(cap), "APP_BODY_TIMEOUT_S": "30"}
    with Server(url, tmp_path, settings=settings) as server:
        time.sleep(0.5)  # the readiness probe's connection is gone
        held = [_slow_body(server.port, path=path) for _ in range(4 * cap)]
        try:
            time.sleep(1.0)
            for sock in held:  # a byte each, as a slow client would
                with contextlib.suppress(OSError):
                    sock.sendall(b" ")
            replies = [
                rawhttp.exchange(
                    server.port,
                    rawhttp.head("GET", "/v1/subjects", f"Authorization: Bearer {token}"),
                )
                for _ in range(5)
            ]
        finally:
            for sock in held:
                sock.close()
    latencies = sorted(round(reply.elapsed_s * 1000, 1) for reply in replies)
    statuses = [reply.status for reply in replies]
    figures.info("slow bodies to %s: legitimate requests %s in %s ms", path, statuses, latencies)
    assert [reply.status for reply in replies] == [200] * 5, replies
    assert latencies[-1] < 2000, latencies


def test_an_authenticated_slow_body_still_has_its_timeout(served: Served) -> None:
    with _slow_body(served.port, f"Authorization: Bearer {served.token}") as sock:
        started = time.monotonic()
        reply = rawhttp.read_reply(sock, started, timeout_s=15)
    _problem(reply, 408, "/problems/request-timeout")
    assert reply.elapsed_s >= 2.9, reply.elapsed_s


# the dashboard's paths and the log (item 9)


@pytest.mark.parametrize(
    "path", ["/dashboard/%00", "/dashboard/app.js%00.png", "/dashboard/%00/../index.html"]
)
def test_a_nul_in_a_dashboard_path_is_a_404(served: Served, path: str) -> None:
    reply = rawhttp.exchange(served.port, rawhttp.head("GET", path))
    _problem(reply, 404, "/problems/not-found")


def test_control_characters_never_reach_the_log_raw(served: Served) -> None:
    marker = f"m{time.monotonic_ns()}"
    path = f"/dashboard/{marker}%0a%1b%5b31mforged%0d%00"
    reply = rawhttp.exchange(served.port, rawhttp.head("GET", path))
    assert reply.status == 404
    time.sleep(0.3)  # the access line is written after the response
    text = served.server.log_text()
    mine = [line for line in text.splitlines() if marker in line]
    assert mine, "no log line names the request"
    assert not [line for line in text.splitlines() if line.startswith("forged")]
    for raw in ("\x1b", "\x00", "\r"):
        assert raw not in text, repr(raw)


# /metrics (item 10)


def test_metrics_needs_its_token(served: Served) -> None:
    with httpx.Client(base_url=served.server.base_url, timeout=10) as client:
        anonymous = client.get("/metrics")
        clinician = client.get("/metrics", headers={"Authorization": f"Bearer {served.token}"})
        scraper = client.get("/metrics", headers={"Authorization": f"Bearer {METRICS_TOKEN}"})
    assert anonymous.status_code == 401
    assert anonymous.headers["content-type"].startswith(PROBLEM_JSON)
    assert clinician.status_code == 401
    assert scraper.status_code == 200
    assert "bodycomp_http_requests_total" in scraper.text


def test_a_logged_path_and_exception_cannot_forge_a_line() -> None:
    # what a handler logs with the request's decoded path (app.errors), as bodycomp serve
    # writes it: every control character escaped, the traceback's frames still lines
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.addFilter(EscapeControlCharacters())
    logger = logging.getLogger("bodycomp.tests.escaping")
    logger.addHandler(handler)
    logger.propagate = False
    path = "/dashboard/x\nforged line\x1b[31m\r\x00\x85"
    try:
        try:
            raise ValueError(f"no file {path}")
        except ValueError:
            logger.exception("unhandled on %s", path)
    finally:
        logger.removeHandler(handler)
    text = stream.getvalue()
    lines = text.splitlines()
    assert lines[0] == "unhandled on /dashboard/x\\nforged line\\x1b[31m\\r\\x00\\x85"
    assert lines[1] == "Traceback (most recent call last):"
    assert lines[-1] == "ValueError: no file /dashboard/x\\nforged line\\x1b[31m\\r\\x00\\x85"
    assert not [line for line in lines if line.startswith("forged")]
    for raw in ("\x1b", "\x00", "\r", "\x85"):
        assert raw not in text, repr(raw)

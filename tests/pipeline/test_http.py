"""pipeline.http against a local HTTP server with scripted failures.

The server (:class:`FileServer`) serves real TLC files built from
../shared/data/real in a temp dir. Each request to a path consumes the next
scripted action for that path (``"ok"`` when the script is exhausted), and every
request is logged, so tests can assert what the client actually sent.
"""

from __future__ import annotations

import hashlib
import socket
import threading
import time
from collections import defaultdict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from pipeline import http
from pipeline.download import check_lookup, check_trips, check_zones_zip
from common.errors import UserError
from tests.helpers import REAL_DIR, requires_real

FAST = http.Settings(connect_timeout_s=2.0, read_timeout_s=2.0, retries=4, backoff_s=0.001)
HTML = b"<!DOCTYPE html><html><body><h1>Service temporarily unavailable</h1></body></html>\n"


# ---------------------------------------------------------------------- server
class _Server(ThreadingHTTPServer):
    def handle_error(self, request, client_address) -> None:
        # A client the tests make hang up mid-request (the download's timeouts and retries) is expected:
        # socketserver would print its traceback into the suite's output, after the test has ended.
        import sys

        if not isinstance(sys.exc_info()[1], (ConnectionResetError, BrokenPipeError)):
            super().handle_error(request, client_address)


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive, as real servers; a cut must close the socket

    def log_message(self, *args) -> None:  # keep pytest output clean
        pass

    def do_GET(self) -> None:
        srv: FileServer = self.server.owner
        path = self.path.split("?")[0]
        action = srv.next_action(path)
        srv.log.append((path, self.headers.get("Range"), action))
        if action in ("404", "403", "500", "503"):
            return self._send_status(int(action))
        body = srv.files.get(path)
        if body is None:
            return self._send_status(404)
        if action == "html":  # an error page with 200, as some proxies and CDNs do
            return self._send(200, HTML, {"Content-Type": "text/html"})
        if action == "stall":  # headers and half the body, then silence
            self._send(200, body[: len(body) // 2], {"Content-Length": str(len(body))}, close=False)
            time.sleep(srv.stall_s)
            self.close_connection = True
            return None
        self._serve_file(body, action)
        return None

    def _serve_file(self, body: bytes, action: str) -> None:
        etag = '"' + hashlib.sha1(body).hexdigest() + '"'
        announced = len(body) + (100 if action == "lie" else 0)
        first = 0
        rng, if_range = self.headers.get("Range"), self.headers.get("If-Range")
        honour = rng and action != "ignore_range" and (if_range is None or if_range == etag)
        headers = {"ETag": etag, "Accept-Ranges": "bytes", "Content-Type": "application/octet-stream"}
        if honour:
            first = int(rng.removeprefix("bytes=").split("-")[0])
            if first >= announced:
                return self._send(416, b"", {"Content-Range": f"bytes */{announced}"})
            headers["Content-Range"] = f"bytes {first}-{announced - 1}/{announced}"
        headers["Content-Length"] = str(announced - first)
        chunk = body[first:]
        if action == "cut":
            chunk = chunk[: len(chunk) // 2]
        cut = action in ("cut", "lie")
        self._send(206 if honour else 200, chunk, headers, close=cut)

    def _send(self, status: int, payload: bytes, headers: dict, close: bool = False) -> None:
        self.send_response(status)
        headers.setdefault("Content-Length", str(len(payload)))
        for k, v in headers.items():
            self.send_header(k, v)
        if close:
            self.send_header("Connection", "close")
            self.close_connection = True
        self.end_headers()
        self.wfile.write(payload)
        self.wfile.flush()

    def _send_status(self, status: int) -> None:
        self._send(status, f"<html>status {status}</html>".encode(), {"Content-Type": "text/html"})


class FileServer:
    """A threaded HTTP server on 127.0.0.1 (ephemeral port) with scripted faults."""

    def __init__(self) -> None:
        self.files: dict[str, bytes] = {}
        self.script: dict[str, list[str]] = defaultdict(list)
        self.log: list[tuple[str, str | None, str]] = []
        self.stall_s = 1.0
        self._lock = threading.Lock()
        self.httpd = _Server(("127.0.0.1", 0), _Handler)
        self.httpd.daemon_threads = True
        self.httpd.owner = self
        self.port = self.httpd.server_address[1]
        self._thread = threading.Thread(target=self.httpd.serve_forever, args=(0.02,), daemon=True)
        self._thread.start()

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.port}{path}"

    def add(self, path: str, body: bytes, *actions: str) -> str:
        self.files[path] = body
        self.script[path] = list(actions)
        return self.url(path)

    def next_action(self, path: str) -> str:
        with self._lock:
            return self.script[path].pop(0) if self.script[path] else "ok"

    def requests(self, path: str) -> list[tuple[str | None, str]]:
        return [(rng, act) for p, rng, act in self.log if p == path]

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server(monkeypatch):
    # A proxy from the environment must not intercept loopback requests.
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
    srv = FileServer()
    yield srv
    srv.close()


@pytest.fixture(scope="session")
def real_files(tmp_path_factory) -> dict[str, bytes]:
    """The three TLC files as bytes, built from ../shared/data/real in a temp dir."""
    if not REAL_DIR.is_dir():
        pytest.skip(f"real TLC fixtures not present at {REAL_DIR}")
    from tests.realdata import LOOKUP, ge_sample_parquet, shapefile_zip

    d = tmp_path_factory.mktemp("real")
    trips = ge_sample_parquet(d / "yellow_tripdata_2019-11.parquet", 11)
    zones = shapefile_zip(d / "taxi_zones.zip")
    return {"trips": trips.read_bytes(), "zones": zones.read_bytes(), "lookup": LOOKUP.read_bytes()}


def closed_port() -> int:
    """A loopback port with nothing listening (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _trips_check(p: Path) -> None:
    check_trips(p, "trips")


# ----------------------------------------------------------------------- tests
@requires_real
@pytest.mark.realdata
def test_download_all_three_verified(server, real_files, tmp_path):
    checks = {"trips": _trips_check, "zones": lambda p: check_zones_zip(p, "zones"),
              "lookup": lambda p: check_lookup(p, "lookup")}
    for key, body in real_files.items():
        url = server.add(f"/{key}", body)
        res = http.download(url, tmp_path / "out" / key, cache_dir=tmp_path / "cache", settings=FAST,
                            check=checks[key])
        got = (tmp_path / "out" / key).read_bytes()
        assert got == body and res.bytes == len(body) and res.attempts == 1 and not res.resumed
        assert hashlib.sha256(got).hexdigest() == hashlib.sha256(body).hexdigest()
    assert not list((tmp_path / "cache").iterdir())  # nothing left behind in the cache


@requires_real
@pytest.mark.realdata
def test_cut_transfer_is_resumed_with_range(server, real_files, tmp_path):
    body = real_files["trips"]
    url = server.add("/t.parquet", body, "cut")
    delays = []
    res = http.download(url, tmp_path / "t.parquet", cache_dir=tmp_path / "cache", settings=FAST,
                        check=_trips_check, sleep=delays.append)
    assert (tmp_path / "t.parquet").read_bytes() == body
    reqs = server.requests("/t.parquet")
    assert reqs[0] == (None, "cut")
    assert reqs[1][0] == f"bytes={len(body) // 2}-"  # resumed exactly where the cut was
    assert res.resumed and res.attempts == 2 and delays == [FAST.backoff_s]


@requires_real
@pytest.mark.realdata
def test_partial_from_earlier_run_is_resumed(server, real_files, tmp_path):
    """A run that dies mid-transfer leaves the .part; the next run continues it."""
    body = real_files["zones"]
    url = server.add("/z.zip", body, "cut", "503")
    no_retry = http.Settings(connect_timeout_s=2, read_timeout_s=2, retries=1, backoff_s=0.001)
    with pytest.raises(http.DownloadError, match="503"):
        http.download(url, tmp_path / "z.zip", cache_dir=tmp_path / "cache", settings=no_retry)
    assert (tmp_path / "cache" / "z.zip.part").stat().st_size == len(body) // 2
    assert not (tmp_path / "z.zip").exists()
    res = http.download(url, tmp_path / "z.zip", cache_dir=tmp_path / "cache", settings=no_retry)
    assert res.resumed and (tmp_path / "z.zip").read_bytes() == body
    assert server.requests("/z.zip")[-1][0] == f"bytes={len(body) // 2}-"


@requires_real
@pytest.mark.realdata
def test_partial_of_another_url_is_not_spliced(server, real_files, tmp_path):
    a = server.add("/a", real_files["zones"], "cut", "404")
    with pytest.raises(http.HttpStatusError):
        http.download(a, tmp_path / "f", cache_dir=tmp_path / "cache", settings=FAST)
    b = server.add("/b", real_files["lookup"])
    http.download(b, tmp_path / "f", cache_dir=tmp_path / "cache", settings=FAST)
    assert (tmp_path / "f").read_bytes() == real_files["lookup"]
    assert server.requests("/b") == [(None, "ok")]


@requires_real
@pytest.mark.realdata
def test_complete_partial_answered_416_is_used(server, real_files, tmp_path):
    body = real_files["lookup"]
    url = server.add("/l.csv", body)
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "l.csv.part").write_bytes(body)
    (cache / "l.csv.part.json").write_text(f'{{"url": "{url}", "validator": null, "total": {len(body)}}}')
    http.download(url, tmp_path / "l.csv", cache_dir=cache, settings=FAST)
    assert (tmp_path / "l.csv").read_bytes() == body
    assert server.requests("/l.csv") == [(f"bytes={len(body)}-", "ok")]  # the server said 416


def test_404_is_immediate_and_names_url(server, tmp_path):
    url = server.add("/missing.parquet", b"x", "404")
    delays = []
    with pytest.raises(http.HttpStatusError, match=r"missing\.parquet: HTTP 404") as ei:
        http.download(url, tmp_path / "m", cache_dir=tmp_path / "cache", settings=FAST, sleep=delays.append)
    assert url in str(ei.value) and ei.value.status == 404
    assert delays == [] and len(server.requests("/missing.parquet")) == 1
    assert not (tmp_path / "m").exists()


def test_403_is_immediate(server, tmp_path):
    url = server.add("/forbidden", b"x", "403", "403")
    with pytest.raises(http.HttpStatusError, match="HTTP 403"):
        http.download(url, tmp_path / "f", cache_dir=tmp_path / "cache", settings=FAST)
    assert len(server.requests("/forbidden")) == 1


@requires_real
@pytest.mark.realdata
def test_5xx_is_retried_with_exponential_backoff(server, real_files, tmp_path):
    body = real_files["lookup"]
    url = server.add("/l.csv", body, "500", "503", "500")
    delays = []
    s = http.Settings(connect_timeout_s=2, read_timeout_s=2, retries=4, backoff_s=0.01)
    res = http.download(url, tmp_path / "l.csv", cache_dir=tmp_path / "cache", settings=s,
                        sleep=delays.append)
    assert (tmp_path / "l.csv").read_bytes() == body and res.attempts == 4
    assert delays == pytest.approx([0.01, 0.02, 0.04])


def test_5xx_gives_up_after_retries(server, tmp_path):
    url = server.add("/down", b"x", *["500"] * 10)
    s = http.Settings(connect_timeout_s=2, read_timeout_s=2, retries=2, backoff_s=0.001)
    with pytest.raises(http.DownloadError, match=r"giving up after 3 attempt\(s\): HTTP 500") as ei:
        http.download(url, tmp_path / "d", cache_dir=tmp_path / "cache", settings=s)
    assert url in str(ei.value) and len(server.requests("/down")) == 3


@requires_real
@pytest.mark.realdata
def test_server_ignoring_range_restarts_cleanly(server, real_files, tmp_path):
    body = real_files["trips"]
    url = server.add("/t.parquet", body, "cut", "ignore_range")
    res = http.download(url, tmp_path / "t.parquet", cache_dir=tmp_path / "cache", settings=FAST,
                        check=_trips_check)
    assert (tmp_path / "t.parquet").read_bytes() == body  # not the half plus the whole
    assert server.requests("/t.parquet")[1] == (f"bytes={len(body) // 2}-", "ignore_range")
    assert not res.resumed


@requires_real
@pytest.mark.realdata
def test_content_length_mismatch_detected(server, real_files, tmp_path):
    body = real_files["trips"]
    url = server.add("/t.parquet", body, *["lie"] * 10)
    s = http.Settings(connect_timeout_s=2, read_timeout_s=2, retries=2, backoff_s=0.001)
    with pytest.raises(http.DownloadError, match=rf"received {len(body)} of {len(body) + 100} bytes"):
        http.download(url, tmp_path / "t.parquet", cache_dir=tmp_path / "cache", settings=s,
                      check=_trips_check)
    assert not (tmp_path / "t.parquet").exists()


@requires_real
@pytest.mark.realdata
def test_html_error_page_rejected_by_magic_check(server, real_files, tmp_path):
    url = server.add("/t.parquet", real_files["trips"], "html")
    pattern = r"expected a parquet trips file, but it starts with b'<!DOCTYPE html>"
    with pytest.raises(UserError, match=pattern):
        http.download(url, tmp_path / "t.parquet", cache_dir=tmp_path / "cache", settings=FAST,
                      check=_trips_check)
    assert not (tmp_path / "t.parquet").exists()
    assert not (tmp_path / "cache" / "t.parquet.part").exists()  # a wrong body is not kept for resuming


@requires_real
@pytest.mark.realdata
def test_stalled_transfer_times_out_and_resumes(server, real_files, tmp_path):
    body = real_files["zones"]
    url = server.add("/z.zip", body, "stall")
    server.stall_s = 1.0
    s = http.Settings(connect_timeout_s=2, read_timeout_s=0.2, retries=2, backoff_s=0.001)
    res = http.download(url, tmp_path / "z.zip", cache_dir=tmp_path / "cache", settings=s)
    assert (tmp_path / "z.zip").read_bytes() == body and res.resumed


@pytest.mark.parametrize("host", ["closed-port", "nonexistent.invalid"])
def test_unreachable_fails_fast(host, tmp_path, monkeypatch):
    monkeypatch.setenv("NO_PROXY", "*")
    url = f"http://127.0.0.1:{closed_port()}/x" if host == "closed-port" else "http://nonexistent.invalid/x"
    slow = http.Settings(connect_timeout_s=5, read_timeout_s=5, retries=4, backoff_s=2.0)
    t0 = time.monotonic()
    with pytest.raises(http.NetworkUnreachable, match="network unreachable"):
        http.download(url, tmp_path / "x", cache_dir=tmp_path / "cache", settings=slow)
    assert time.monotonic() - t0 < 3.0  # no backoff loop (it would take 30 s)


def test_unreachable_reason_walks_the_cause_chain():
    try:
        try:
            raise socket.gaierror(-2, "Name or service not known")
        except OSError as inner:
            raise RuntimeError("wrapped") from inner
    except RuntimeError as exc:
        assert http.unreachable_reason(exc) == "the host name cannot be resolved"
    assert http.unreachable_reason(TimeoutError("slow")) is None


def test_content_range_parsing():
    assert http._content_range("bytes 10-99/100") == (10, 100)
    assert http._content_range("bytes */100") == (None, 100)
    assert http._content_range("bytes 0-9/*") == (0, None)
    assert http._content_range(None) == (None, None)

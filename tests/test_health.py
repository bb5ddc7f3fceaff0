"""``blimp health``: each check passes on the real thing and fails, naming why, without it (a real zenoh
router in process, a real HTTP server, real files)."""

from __future__ import annotations

import http.server
import io
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import free_tcp_port

from blimp import wire
from blimp.health_cli import main as health
from blimp.zenoh_session import session_config


def _run(argv: list[str]) -> tuple[int, str]:
    import contextlib

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = health(argv)
    return rc, out.getvalue()


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = zenoh.open(session_config("router", listen=[endpoint]))
    yield endpoint
    session.close()


def test_zenoh_checks(router: str) -> None:
    import zenoh

    rc, text = _run(["--connect", router])
    assert rc == 0 and "ok: zenoh: session open" in text and "1 router(s)" in text, text
    # an input that flows passes; one that does not fails, naming its key
    publisher = zenoh.open(session_config("client", [router]))
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            publisher.put(wire.key("blimp1", "vehicle/status"), b"{}")
            time.sleep(0.05)

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    try:
        rc, text = _run(["--connect", router, "--expect", "vehicle/status", "--timeout", "3"])
        assert rc == 0 and "ok: zenoh: blimp/blimp1/vehicle/status received" in text, text
        rc, text = _run(["--connect", router, "--expect", "vehicle/status", "--expect", "gcs/status",
                         "--timeout", "1"])
        assert rc == 1 and "FAIL: zenoh: blimp/blimp1/gcs/status no sample within 1 s" in text, text
        rc, text = _run(["--connect", router, "--vehicle-id", "blimp2", "--expect", "vehicle/status",
                         "--timeout", "0.5"])
        assert rc == 1 and "FAIL: zenoh: blimp/blimp2/vehicle/status" in text, text
    finally:
        stop.set()
        t.join()
        publisher.close()
    rc, text = _run(["--connect", f"tcp/127.0.0.1:{free_tcp_port()}"])  # nobody there
    assert rc == 1 and text.startswith("FAIL: zenoh: cannot open a zenoh session"), text


def test_http_check() -> None:
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            self.send_response(200 if self.path == "/" else 404)
            self.end_headers()

        def log_message(self, *args: Any) -> None:
            pass

    server = http.server.HTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_port}"
    try:
        assert _run(["--http", f"{url}/"]) == (0, f"ok: http: {url}/ answered 200\n")
        rc, text = _run(["--http", f"{url}/missing"])
        assert rc == 1 and "FAIL: http:" in text and "404" in text, text
    finally:
        server.shutdown()
        server.server_close()
    rc, text = _run(["--http", f"{url}/", "--timeout", "1"])
    assert rc == 1 and "Connection refused" in text, text


def test_fresh_log_check(tmp_path: Path) -> None:
    rc, text = _run(["--fresh-log", str(tmp_path)])
    assert rc == 1 and f"FAIL: log: no *.mcap in {tmp_path}" in text
    old, new = tmp_path / "flight-1.mcap", tmp_path / "flight-2.mcap"
    old.write_bytes(b"x")
    os.utime(old, (time.time() - 60, time.time() - 60))
    rc, text = _run(["--fresh-log", str(tmp_path), "--max-age", "10"])
    assert rc == 1 and "FAIL: log: flight-1.mcap written 6" in text, text
    new.write_bytes(b"x")
    rc, text = _run(["--fresh-log", str(tmp_path), "--max-age", "10"])
    assert rc == 0 and "ok: log: flight-2.mcap written 0." in text, text
    assert _run(["--fresh-log", str(new)])[0] == 1  # not a directory


def test_usage_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert health([]) == 2
    assert "nothing to check" in capsys.readouterr().err
    assert health(["--expect", "vehicle/status"]) == 2
    assert "--expect needs --connect" in capsys.readouterr().err

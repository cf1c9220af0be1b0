"""A live web view of an online run, served on 127.0.0.1 from the run's log.

:class:`Dashboard` serves one page and its assets (no CDN, nothing from outside) and a JSON
endpoint with the log's ticks; the page polls it and redraws: the constrained outputs
against their limits, the set-points, the step residual and alpha, and the fault counters.
It reads the log directory, so it shows a run live while a :class:`~feedbackopt.online.Runner`
writes it (in this process or another) or afterwards; each poll reads only the record
batches appended since the last (:class:`~feedbackopt.online.log.LogTail`).
"""

from __future__ import annotations

import json
import math
import os
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlparse

from ...errors import InvalidArgumentError
from ..log import LogTail
from ..result import FAULTS

__all__ = ["Dashboard", "LOOPBACK_HOSTS", "log_payload"]

#: the only addresses the dashboard binds to
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")

_ASSETS = {"/": ("index.html", "text/html; charset=utf-8"),
           "/static/app.js": ("app.js", "text/javascript; charset=utf-8"),
           "/static/style.css": ("style.css", "text/css; charset=utf-8")}


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "item"):
        return _clean(value.item())
    return value


def log_payload(log: str | os.PathLike[str], since: int = 0, *,
                tail: LogTail | None = None) -> dict[str, Any]:
    """What the page reads: the log's run description and its rows from row ``since`` on.

    Parameters
    ----------
    log : path-like
        The log directory.
    since : int
        Rows the page has already (>= 0).
    tail : LogTail, optional
        A reader kept between calls (the dashboard keeps one): only what was appended since
        its last poll is read from disk. Without it the whole log is read.

    Returns
    -------
    dict
        ``meta`` (the last segment's run description), ``n_rows``, ``columns`` and ``rows``
        (lists of values per column from row ``since``, NaN as null), ``faults`` (totals per
        fault over the whole log), ``status`` (of the last end row, or "running"),
        ``truncated`` (segments not closed).
    """
    if tail is None:
        tail = LogTail(log)
    tail.poll()
    if tail.n_segments == 0:
        return {"meta": None, "n_rows": 0, "columns": [], "rows": {}, "since": since,
                "faults": dict.fromkeys(FAULTS, 0), "status": "waiting", "truncated": []}
    part = tail.frame(since)
    rows = {c: [_clean(v) for v in part[c].tolist()] for c in part.columns}
    metas = [m for m in tail.metas if m]
    return {"meta": metas[-1] if metas else None, "n_rows": tail.n_rows,
            "columns": list(part.columns), "rows": rows, "since": since,
            "faults": tail.faults, "status": tail.status, "truncated": tail.truncated}


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the library never prints
        return

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        url = urlparse(self.path)
        if url.path in _ASSETS:
            name, kind = _ASSETS[url.path]
            body = resources.files(__package__).joinpath("static", name).read_bytes()
            self._send(HTTPStatus.OK, kind, body)
        elif url.path == "/api/log":
            try:
                since = max(0, int(parse_qs(url.query).get("since", ["0"])[0]))
            except ValueError:
                self._send(HTTPStatus.BAD_REQUEST, "text/plain", b"since must be an integer")
                return
            try:
                with self.server.lock:  # one reader, polled by every request in turn
                    payload = log_payload(self.server.log, since, tail=self.server.tail)
            except Exception as exc:  # noqa: BLE001 - shown on the page, the server goes on
                payload = {"error": f"{type(exc).__name__}: {exc}"}
            self._send(HTTPStatus.OK, "application/json", json.dumps(payload).encode())
        else:
            self._send(HTTPStatus.NOT_FOUND, "text/plain", b"not found")

    def _send(self, status: HTTPStatus, kind: str, body: bytes) -> None:
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    log: Path
    tail: LogTail
    lock: threading.Lock


class Dashboard:
    """Serve the live view of the log at ``log`` on ``http://127.0.0.1:PORT/``.

    Parameters
    ----------
    log : path-like
        The log directory of a run (it may not exist yet: the page waits for it).
    host : str
        A loopback address ("127.0.0.1", the default, "localhost" or "::1"); nothing else.
    port : int
        The port (0, the default: a free one; see :attr:`url`).

    Examples
    --------
    ::

        with Dashboard("run-log") as board:
            print(board.url)        # open it in a browser
            runner.run(3600)
    """

    def __init__(self, log: str | os.PathLike[str], *, host: str = "127.0.0.1", port: int = 0) -> None:
        if host not in LOOPBACK_HOSTS:
            raise InvalidArgumentError(f"host must be a loopback address {LOOPBACK_HOSTS}, got {host!r} "
                                       "(the dashboard is not served beyond this machine)")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise InvalidArgumentError(f"port must be an integer in [0, 65535], got {port!r}")
        self.log = Path(log)
        self.host, self._port = host, port
        self._server: _Server | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's address (after :meth:`start`)."""
        if self._server is None:
            raise InvalidArgumentError("the dashboard is not started (call start())")
        host, port = self._server.server_address[:2]
        host = host.decode() if isinstance(host, bytes) else str(host)
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{port}/"

    def start(self) -> Dashboard:
        """Serve in a background thread; returns self."""
        if self._server is not None:
            return self
        import socket

        cls = type("_Server6", (_Server,), {"address_family": socket.AF_INET6}) if self.host == "::1" \
            else _Server
        server = cls((self.host, self._port), _Handler)
        server.log = self.log
        server.tail = LogTail(self.log)
        server.lock = threading.Lock()
        self._server = server
        self._thread = threading.Thread(target=server.serve_forever, name="feedbackopt-dashboard",
                                        daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Serve in this thread until interrupted (the command line's way)."""
        self.start()
        assert self._thread is not None
        try:
            while self._thread.is_alive():
                self._thread.join(0.5)
        finally:
            self.stop()

    def stop(self) -> None:
        """Stop serving and close the port."""
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        self._thread = None

    def __enter__(self) -> Dashboard:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

"""Serve one page on 127.0.0.1 until interrupted (``view --serve``); a ``Host`` other than the
server's own is refused with 421 (DNS rebinding)."""

from __future__ import annotations

import errno
import http.server

from candidefit.errors import InputError

__all__ = ["PageServer", "LOCAL_HOSTS"]

#: The host names a request may address the server by (with the served port).
LOCAL_HOSTS = ("127.0.0.1", "localhost", "[::1]")


class _Handler(http.server.BaseHTTPRequestHandler):
    """GET ``/`` (or ``/index.html``): the page; anything else: 404; another ``Host``: 421.
    Quiet (no request log)."""

    page: bytes = b""

    def _host_is_local(self) -> bool:
        port = self.server.server_address[1]  # type: ignore[index]  # an (address, port) pair for AF_INET
        host = (self.headers.get("Host") or "").strip().lower()
        return host in {f"{name}:{port}" for name in LOCAL_HOSTS}

    def do_GET(self) -> None:  # noqa: N802 - http.server's API
        if not self._host_is_local():
            self.send_error(421, "Misdirected Request", "this server answers requests to 127.0.0.1 only")
            return
        if self.path.split("?", 1)[0] not in ("/", "/index.html"):
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(self.page)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(self.page)

    def log_message(self, format, *args) -> None:  # noqa: A002 - http.server's API
        pass


class PageServer(http.server.ThreadingHTTPServer):
    """An HTTP server of one page ``html`` on 127.0.0.1 at ``url`` (``port`` 0: a free one); as a
    context manager it releases the port. InputError (``param='port'``) when the port cannot be used."""

    daemon_threads = True

    def __init__(self, html: str, port: int = 0):
        handler = type("PageHandler", (_Handler,), {"page": html.encode("utf-8")})
        try:
            super().__init__(("127.0.0.1", port), handler)
        except OSError as exc:
            why = "is in use" if exc.errno == errno.EADDRINUSE else f"cannot be served ({exc.strerror or exc})"
            raise InputError(f"port {port} {why}: give another one, or 0 for a free one", param="port") from None
        self.url = f"http://127.0.0.1:{self.server_address[1]}/"

    def serve_until(self) -> None:
        """Answer requests until Ctrl-C (KeyboardInterrupt propagates) or ``shutdown()`` from another thread."""
        self.serve_forever(poll_interval=0.2)

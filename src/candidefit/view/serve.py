"""Serve one page on 127.0.0.1 until interrupted (``candidefit view --serve``)."""

from __future__ import annotations

import http.server
import threading
from collections.abc import Callable

__all__ = ["PageServer", "serve_page"]


class _Handler(http.server.BaseHTTPRequestHandler):
    """GET ``/`` (or ``/index.html``): the page; anything else: 404. Quiet (no request log)."""

    page: bytes = b""

    def do_GET(self) -> None:  # noqa: N802 - http.server's API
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


class PageServer:
    """An HTTP server of one page on ``127.0.0.1`` (a free port unless ``port`` is given).

    Parameters
    ----------
    html : str
        The page.
    port : int
        0: a free port, chosen by the system.

    Attributes
    ----------
    url : str
        ``http://127.0.0.1:PORT/``.
    """

    def __init__(self, html: str, port: int = 0):
        handler = type("PageHandler", (_Handler,), {"page": html.encode("utf-8")})
        self._server = http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)
        self._server.daemon_threads = True
        self.url = f"http://127.0.0.1:{self._server.server_address[1]}/"

    def serve_forever(self) -> None:
        """Answer requests until :meth:`shutdown` (from another thread) or an exception."""
        self._server.serve_forever(poll_interval=0.2)

    def shutdown(self) -> None:
        """Stop :meth:`serve_forever` (from another thread)."""
        self._server.shutdown()

    def close(self) -> None:
        """Release the port."""
        self._server.server_close()

    def __enter__(self) -> PageServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def serve_page(html: str, port: int = 0, ready: Callable[[str], None] | None = None,
               stop: threading.Event | None = None) -> None:
    """Serve ``html`` on 127.0.0.1 until Ctrl-C (KeyboardInterrupt, which propagates after the
    port is released) or until ``stop`` is set.

    Parameters
    ----------
    html : str
    port : int
        0: a free port.
    ready : callable, optional
        Called with the URL once the server listens.
    stop : threading.Event, optional
        Set from another thread to stop serving.
    """
    with PageServer(html, port) as server:
        if ready is not None:
            ready(server.url)
        if stop is None:
            server.serve_forever()
            return
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            stop.wait()
        finally:
            server.shutdown()
            thread.join()

"""The Rerun web viewer on 127.0.0.1, silent toward the internet.

The viewer page Rerun 0.41 serves asks, besides its own server, for a web font
(fonts.googleapis.com), the latest release (api.github.com), the examples manifest
(app.rerun.io) and usage analytics (tel.rerun.io); the page makes these requests from the
browser, whatever the server's analytics setting (checked in Chromium). So the viewer runs on
an internal port, with analytics off for its own process (a private configuration of
``rerun analytics disable``), and the page is served through a small proxy on the public port
that adds a Content-Security-Policy allowing nothing but this machine's viewer and its data
proxy: the browser then sends none of those requests, and the viewer works without them.
"""

from __future__ import annotations

import http.client
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

log = logging.getLogger("adhesion.dashboard")
LOOPBACK = "127.0.0.1"
# <link> elements of the viewer's page that point off this machine (Google's web font)
OUTSIDE_LINKS = re.compile(rb"<link\b[^>]*?https?://(?!127\.0\.0\.1)[^>]*>", re.DOTALL)


class ViewerMissing(FileNotFoundError):
    """No ``rerun`` executable beside this interpreter nor on PATH."""


def find_rerun() -> str:
    """The ``rerun`` executable of this environment: beside the running interpreter (a venv's
    bin/, found without activating it), else on PATH. ViewerMissing if neither has one."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise ViewerMissing(
            f"no rerun executable beside {sys.executable} nor on PATH: the web viewer needs the "
            "rerun-sdk package installed in this environment"
        )
    return found


def content_security_policy(grpc_port: int) -> str:
    data = f"http://{LOOPBACK}:{grpc_port}"
    return (
        "default-src 'self'; "
        "script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval'; "
        "style-src 'self' 'unsafe-inline'; font-src 'self' data:; img-src 'self' data: blob:; "
        f"connect-src 'self' {data} ws://{LOOPBACK}:{grpc_port}; worker-src 'self' blob:; "
        "frame-ancestors 'self'"
    )


def _handler(upstream_port: int, csp: str):
    class Proxy(BaseHTTPRequestHandler):
        protocol_version = "HTTP/1.1"

        def do_GET(self):  # noqa: N802 (http.server's name)
            conn = http.client.HTTPConnection(LOOPBACK, upstream_port, timeout=30)
            try:
                conn.request("GET", self.path, headers={"Accept-Encoding": "identity"})
                resp = conn.getresponse()
                body = resp.read()
                if "text/html" in (resp.getheader("Content-Type") or ""):
                    body = OUTSIDE_LINKS.sub(b"", body)  # the web font: the policy would refuse it anyway
            except OSError as exc:
                self.send_error(502, f"the Rerun viewer does not answer: {exc}")
                return
            finally:
                conn.close()
            self.send_response(resp.status)
            for name, value in resp.getheaders():
                if name.lower() not in ("content-length", "connection", "transfer-encoding", "content-security-policy"):
                    self.send_header(name, value)
            self.send_header("Content-Security-Policy", csp)
            self.send_header("Referrer-Policy", "no-referrer")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, fmt, *args):
            log.debug("web viewer proxy: " + fmt, *args)

    return Proxy


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


class WebViewer:
    """``rerun --serve-web`` on an internal port with analytics off, behind a CSP proxy on
    ``web_port``; the SDK logs to the viewer's gRPC proxy on ``grpc_port``."""

    def __init__(self, grpc_port: int, web_port: int, executable: str | None = None):
        self.grpc_port, self.web_port = grpc_port, web_port
        self.executable = executable or find_rerun()
        self._home = tempfile.mkdtemp(prefix="adhesion-rerun-")
        self._env = {**os.environ, "XDG_CONFIG_HOME": self._home, "XDG_DATA_HOME": self._home, "HOME": self._home}
        self._proc: subprocess.Popen | None = None
        self._server: ThreadingHTTPServer | None = None

    @property
    def url(self) -> str:
        return f"http://{LOOPBACK}:{self.web_port}/?url=rerun%2Bhttp://{LOOPBACK}:{self.grpc_port}/proxy"

    def start(self, timeout: float = 20.0) -> WebViewer:
        subprocess.run([self.executable, "analytics", "disable"], env=self._env, capture_output=True, check=False)
        internal = _free_port()
        self._proc = subprocess.Popen([self.executable, "--serve-web", "--bind", LOOPBACK, "--port",
                                       str(self.grpc_port), "--web-viewer-port", str(internal)],
                                      env=self._env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      start_new_session=True)  # fmt: skip
        self._server = ThreadingHTTPServer(
            (LOOPBACK, self.web_port), _handler(internal, content_security_policy(self.grpc_port))
        )
        self._server.daemon_threads = True
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:  # until the viewer's page is served
            try:
                conn = http.client.HTTPConnection(LOOPBACK, internal, timeout=1)
                conn.request("GET", "/")
                ok = conn.getresponse().status == 200
                conn.close()
                if ok:
                    return self
            except OSError:
                pass
            if self._proc.poll() is not None:
                break
            time.sleep(0.1)
        self.stop()
        raise OSError(f"the Rerun web viewer did not start ({self.executable}); is port {self.grpc_port} free?")

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
        if self._proc is not None:
            # its own process group: the `rerun` script starts the viewer binary as a child
            for sig, wait in ((signal.SIGTERM, 3), (signal.SIGKILL, 3)):
                try:
                    os.killpg(self._proc.pid, sig)
                    self._proc.wait(timeout=wait)
                    break
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    continue
            self._proc = None
        shutil.rmtree(self._home, ignore_errors=True)

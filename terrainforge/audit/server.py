"""The audit page, served locally by the standard library's threading HTTP server.

Routes: `/` the page, `/static/<name>` its script and style (a fixed list), `/files/<path>` the
preview files under the audit folder's `previews/` (nothing else on disk is reachable),
`GET /api/state` the sample with every verdict so far, `POST /api/verdict/<index>` one verdict.

Every request path is decoded once; a path that still holds an escape after that (double
encoding), a `..` or empty segment, a backslash or a NUL is refused, and the resolved file must lie
under `previews/` (so a symlink out of it is refused too). POST bodies must be JSON of at most
`MAX_BODY` bytes; anything else gets a 4xx and changes nothing. A server bound to a loopback
address answers only requests whose Host names it (a page elsewhere cannot reach it by DNS
rebinding), and the API refuses cross-origin requests.
"""

from __future__ import annotations

import json
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import unquote, urlsplit

from terrainforge.audit.render import PREVIEW_DIR, PREVIEW_MANIFEST
from terrainforge.audit.sampling import CATEGORY_LABELS, load_sample
from terrainforge.audit.verdicts import FAILURE_MODES, MAX_NOTE_CHARS, VerdictError, VerdictStore

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
MAX_BODY = 16 * 1024
STATIC_FILES = {"app.js": "text/javascript; charset=utf-8", "app.css": "text/css; charset=utf-8"}
FILE_TYPES = {".png": "image/png", ".gif": "image/gif", ".json": "application/json"}
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "Content-Security-Policy": "default-src 'self'; img-src 'self'; frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
}


def _static(name: str) -> bytes:
    return resources.files("terrainforge.audit").joinpath("static", name).read_bytes()


class AuditState:
    """What the handlers share: the sample, the verdict store and the preview manifests."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder).resolve()
        self.sample = load_sample(self.folder)
        self.previews = (self.folder / PREVIEW_DIR).resolve()
        self.store = VerdictStore(self.folder, [c.clip_id for c in self.sample.clips])

    def preview(self, index: int) -> dict | None:
        try:
            manifest = json.loads((self.previews / f"{index:04d}" / PREVIEW_MANIFEST).read_text())
        except (FileNotFoundError, ValueError):
            failed = self.previews / f"{index:04d}" / "failed.txt"
            return {"error": failed.read_text().strip()} if failed.exists() else None
        base = f"/files/{index:04d}/"
        return {"keyframes": [dict(k, url=base + k["file"]) for k in manifest["keyframes"]],
                "animation": base + manifest["animation"]}

    def state(self) -> dict:
        verdicts = self.store.load()
        clips = [dict(c.to_dict(), category_label=CATEGORY_LABELS[c.category], preview=self.preview(c.index))
                 for c in self.sample.clips]
        return {"dataset": self.sample.dataset, "dataset_sha256": self.sample.dataset_sha256,
                "total": len(clips), "judged": len(verdicts), "clips": clips,
                "verdicts": {str(i): v for i, v in verdicts.items()},
                "failure_modes": [[k, v] for k, v in FAILURE_MODES.items()], "max_note": MAX_NOTE_CHARS}

    def resolve_file(self, encoded: str) -> Path | None:
        """The preview file that `encoded` (the URL path after /files/) names, or None."""
        try:
            path = unquote(encoded, errors="strict")
        except UnicodeDecodeError:
            return None
        if "%" in path or "\\" in path or "\0" in path:
            return None
        parts = path.split("/")
        if any(part in ("", ".", "..") for part in parts):
            return None
        target = (self.previews / path).resolve()
        if not target.is_relative_to(self.previews) or not target.is_file():
            return None
        return target if target.suffix in FILE_TYPES else None


class AuditHandler(BaseHTTPRequestHandler):
    server_version = "terrainforge-audit"
    protocol_version = "HTTP/1.1"

    @property
    def audit(self) -> AuditState:
        return self.server.audit  # type: ignore[attr-defined]

    def log_message(self, format, *args):  # the terminal shows the progress, not each request
        if getattr(self.server, "verbose", False):
            super().log_message(format, *args)

    # ---- responses ----
    def _send(self, status: int, body: bytes, content_type: str, cache: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        for key, value in SECURITY_HEADERS.items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, payload) -> None:
        self._send(status, json.dumps(payload).encode(), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"error": message})

    def _host_ok(self) -> bool:
        host, port = self.server.server_address[:2]
        if host not in ("127.0.0.1", "::1"):
            return True
        allowed = {f"{name}:{port}" for name in LOOPBACK_NAMES}
        return self.headers.get("Host", "") in allowed

    def _same_origin(self) -> bool:
        origin = self.headers.get("Origin")
        return origin is None or origin == f"http://{self.headers.get('Host', '')}"

    # ---- methods ----
    def do_GET(self):
        if not self._host_ok():
            return self._error(HTTPStatus.MISDIRECTED_REQUEST, "unknown Host")
        path = urlsplit(self.path).path
        if path in ("/", "/index.html"):
            return self._send(200, _static("index.html"), "text/html; charset=utf-8")
        if path.startswith("/static/"):
            name = path[len("/static/"):]
            if name in STATIC_FILES:
                return self._send(200, _static(name), STATIC_FILES[name])
            return self._error(404, "not found")
        if path == "/api/state":
            return self._json(200, self.audit.state())
        if path.startswith("/files/"):
            target = self.audit.resolve_file(path[len("/files/"):])
            if target is None:
                return self._error(404, "not found")
            return self._send(200, target.read_bytes(), FILE_TYPES[target.suffix], cache=True)
        return self._error(404, "not found")

    do_HEAD = do_GET

    def do_POST(self):
        if not self._host_ok():
            return self._error(HTTPStatus.MISDIRECTED_REQUEST, "unknown Host")
        if not self._same_origin():
            return self._error(403, "cross-origin requests are refused")
        path = urlsplit(self.path).path
        prefix = "/api/verdict/"
        if not path.startswith(prefix) or not path[len(prefix):].isdigit():
            return self._error(404, "not found")
        index = int(path[len(prefix):])
        if not 0 <= index < len(self.audit.sample.clips):
            return self._error(404, f"no clip {index} in this sample")
        if self.headers.get("Content-Type", "").split(";")[0].strip() != "application/json":
            return self._error(415, "send the verdict as application/json")
        length = self.headers.get("Content-Length")
        if length is None or not length.isdigit():
            return self._error(411, "Content-Length required")
        if int(length) > MAX_BODY:
            self.close_connection = True  # the body is not read: do not parse it as the next request
            return self._error(413, f"a verdict is at most {MAX_BODY} bytes")
        body = self.rfile.read(int(length))
        try:
            payload = json.loads(body.decode("utf-8"))
            verdict = self.audit.store.save(index, payload)
        except (UnicodeDecodeError, ValueError) as error:
            message = str(error) if isinstance(error, VerdictError) else "the body is not valid JSON"
            return self._error(400, message)
        judged = len(self.audit.store.load())
        return self._json(200, {"saved": verdict, "judged": judged, "total": len(self.audit.sample.clips)})

    def _not_allowed(self):
        self._error(405, "method not allowed")

    do_PUT = do_DELETE = do_PATCH = _not_allowed


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 128  # the default 5 resets connections when a burst of verdicts arrives


class AuditServer:
    """The page's server for one audit folder: `start()` in a thread (tests) or `serve_forever()`."""

    def __init__(self, folder: str | Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 verbose: bool = False):
        state = AuditState(folder)
        self.httpd = _Server((host, port), AuditHandler)
        self.httpd.audit = state  # type: ignore[attr-defined]
        self.httpd.verbose = verbose  # type: ignore[attr-defined]
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{'[' + host + ']' if ':' in host else host}:{port}/"

    def start(self) -> "AuditServer":
        # a short poll interval makes stop() quick (shutdown waits for the loop to look)
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05},
                                        daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self.httpd.serve_forever()

    def stop(self) -> None:
        if self._thread is not None:
            self.httpd.shutdown()
            self._thread.join()
            self._thread = None
        self.httpd.server_close()

"""A local stand-in for the Hugging Face Hub's file endpoint, for tests of ``m2s weights download``.

A threaded HTTP server on 127.0.0.1 answers ``HEAD``/``GET /<repo_id>/resolve/<revision>/<filename>`` the way the
Hub does (``X-Repo-Commit``, ``ETag``, ``Content-Length``; ``Range`` requests; ``404`` with ``X-Error-Code:
RevisionNotFound`` / ``EntryNotFound``), so ``huggingface_hub`` runs unchanged with ``HF_ENDPOINT`` pointed at it.
"""

from __future__ import annotations

import hashlib
import re
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

_PATH = re.compile(r"^/(?P<repo>[^/]+/[^/]+)/resolve/(?P<rev>[^/]+)/(?P<file>.+)$")


class FakeHub:
    """``with FakeHub({(repo_id, filename): payload}) as hub: hub.endpoint`` serves those files at any revision but
    the ones in ``missing_revisions``; ``hub.requests`` records (method, path) of every request."""

    def __init__(self, files: dict[tuple[str, str], bytes], missing_revisions: tuple[str, ...] = ()):
        self.files = dict(files)
        self.missing_revisions = set(missing_revisions)
        self.requests: list[tuple[str, str]] = []
        hub = self

        class Handler(BaseHTTPRequestHandler):
            def do_HEAD(self):  # noqa: N802 - http.server's naming
                hub._answer(self, body=False)

            def do_GET(self):  # noqa: N802
                hub._answer(self, body=True)

            def log_message(self, *args):  # quiet
                pass

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self._server.server_address[1]}"

    def __enter__(self) -> FakeHub:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._server.shutdown()
        self._server.server_close()

    def _answer(self, handler: BaseHTTPRequestHandler, *, body: bool) -> None:
        self.requests.append((handler.command, handler.path))
        match = _PATH.match(handler.path.split("?")[0])
        payload = self.files.get((match["repo"], match["file"])) if match else None
        if match and match["rev"] in self.missing_revisions:
            return _error(handler, "RevisionNotFound", "Invalid rev id")
        if payload is None:
            return _error(handler, "EntryNotFound", "Entry not found")
        rev = match["rev"]
        commit = rev if re.fullmatch(r"[0-9a-f]{40}", rev) else hashlib.sha1(rev.encode()).hexdigest()
        start = 0
        ranged = re.fullmatch(r"bytes=(\d+)-", handler.headers.get("Range", ""))
        if ranged:
            start = int(ranged[1])
        handler.send_response(206 if ranged else 200)
        handler.send_header("X-Repo-Commit", commit)
        handler.send_header("ETag", f'"{hashlib.sha256(payload).hexdigest()}"')
        handler.send_header("Content-Length", str(len(payload) - start))
        if ranged:
            handler.send_header("Content-Range", f"bytes {start}-{len(payload) - 1}/{len(payload)}")
        handler.end_headers()
        if body:
            handler.wfile.write(payload[start:])


def _error(handler: BaseHTTPRequestHandler, code: str, message: str) -> None:
    text = message.encode()
    handler.send_response(404)
    handler.send_header("X-Error-Code", code)
    handler.send_header("X-Error-Message", message)
    handler.send_header("Content-Length", str(len(text)))
    handler.end_headers()
    if handler.command == "GET":
        handler.wfile.write(text)

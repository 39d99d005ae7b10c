"""``uupl serve``: the web app (standard library ``http.server``, one page, a JSON API).

Routes (all JSON unless noted; errors are ``{"error": {"code", "message"}}`` with a 4xx
status, change nothing and close the connection; other methods get 405):

* ``GET /`` — the page (``static/index.html``, self-contained: no CDN, no build step);
* ``GET /api/config`` — the server's task and settings;
* ``POST /api/sessions`` ``{"participant": "p01"}`` — resume the participant's unfinished
  session on this task, or start one (``"resume": false`` always starts one);
* ``GET /api/sessions/<id>`` — the session's state and pending pair or query;
* ``POST /api/sessions/<id>/calibration`` ``{"mode": "run" | "reuse" | "skip"}``;
* ``POST /api/sessions/<id>/calibration/answers`` ``{"index": k, "level": 1..4}``;
* ``POST /api/sessions/<id>/calibration/finish`` — end the wizard early;
* ``POST /api/sessions/<id>/answers`` ``{"query": k, "choice": "a" | "b" | "tie", "level": 1..4}``
  (``"tie"``, "no preference", only with ``--allow-ties``);
* ``GET /api/sessions/<id>/map`` — the learned function for display (403 with
  ``--no-map``);
* ``GET /api/sessions/<id>/items/<k>/image`` — an item's image (only from the task folder);
* ``GET /api/sessions/<id>/background`` — the 2-D task's table picture, if one was given;
* ``GET /api/sessions/<id>/files/<name>`` — an output file of a finished session.

Each request runs in its own thread; each session has its own lock, so participants
never wait for each other's model updates (the heavy calls release the GIL). A connection
silent for :data:`REQUEST_TIMEOUT` seconds is dropped. Every body is read whole (chunked
ones are refused), and the connection is closed after any error, so no request can hide
in the body of another.
"""

from __future__ import annotations

import ipaddress
import json
import socket
import sys
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from uupl.elicit import outputs
from uupl.elicit.errors import BadRequestError, ElicitError, NotFoundError
from uupl.elicit.session import LEVEL_NAMES, SessionManager

#: Largest request body accepted.
MAX_BODY = 64 * 1024
#: Seconds a connection may stay silent (mid-request or between requests) before the
#: server drops it, so a client that never finishes its body cannot hold a thread.
REQUEST_TIMEOUT = 30.0


class UnsupportedMediaError(ElicitError):
    """A POST whose body is not declared as JSON."""

    status = 415
    code = "unsupported_media_type"


class ForbiddenHostError(ElicitError):
    """A request naming another host than the loopback address the server is bound to."""

    status = 403
    code = "forbidden_host"


class MapHiddenError(ElicitError):
    """The learned map of a server started with ``--no-map``."""

    status = 403
    code = "map_hidden"


class LengthRequiredError(ElicitError):
    """A body sent in chunks (``Transfer-Encoding``): only ``Content-Length`` bodies are read."""

    status = 411
    code = "length_required"


class MethodNotAllowedError(ElicitError):
    """A method other than GET, HEAD and POST."""

    status = 405
    code = "method_not_allowed"


class RequestTimeoutError(ElicitError):
    """The client stopped sending before its body was complete."""

    status = 408
    code = "request_timeout"


_FILE_TYPES = {".json": "application/json", ".csv": "text/csv; charset=utf-8",
               ".png": "image/png"}


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an IP address, or the name ``localhost``) is on the loopback
    interface: ``127.0.0.0/8`` or ``::1``."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def page() -> bytes:
    """The single page of the app, from the installed package."""
    return (resources.files("uupl.elicit") / "static" / "index.html").read_bytes()


class ElicitServer(ThreadingHTTPServer):
    """The HTTP server of one data folder and one task."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], manager: SessionManager,
                 show_map: bool = True, quiet: bool = True) -> None:
        if ":" in address[0]:
            self.address_family = socket.AF_INET6
        super().__init__(address, Handler)
        self.manager = manager
        self.show_map = show_map
        self.quiet = quiet

    @property
    def url(self) -> str:
        """The address to open in a browser."""
        host, port = self.server_address[:2]
        host = str(host)
        return f"http://[{host}]:{port}/" if ":" in host else f"http://{host}:{port}/"


class Handler(BaseHTTPRequestHandler):
    """Routes one request."""

    server: ElicitServer
    protocol_version = "HTTP/1.1"
    timeout = REQUEST_TIMEOUT

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib name
        """Access log on stderr unless the server is quiet."""
        if not self.server.quiet:
            sys.stderr.write(f"{self.address_string()} - {format % args}\n")

    # ------------------------------------------------------------------ plumbing
    def _send(self, status: int, body: bytes, ctype: str, close: bool = False) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        if status == 405:
            self.send_header("Allow", "GET, HEAD, POST")
        if close:
            self.send_header("Connection", "close")  # also ends this connection's loop
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, data: Any, status: int = 200, close: bool = False) -> None:
        try:
            text = json.dumps(data, allow_nan=False)
        except ValueError as e:  # NaN or infinity: a bug here, never invalid JSON out
            self._error(500, "internal", f"the response is not valid JSON ({e})")
            return
        self._send(status, text.encode(), "application/json", close)

    def _error(self, status: int, code: str, message: str) -> None:
        """An error response; the connection is closed after it, so no unread part of the
        request is ever taken for the next one."""
        self._json({"error": {"code": code, "message": message}}, status, close=True)

    def send_error(self, code: int, message: str | None = None,
                   explain: str | None = None) -> None:
        """The standard library's own refusals (an unknown method, a malformed request
        line, headers too long) as JSON errors too."""
        phrase = self.responses.get(code, ("Error", ""))[0]
        self._error(code, phrase.lower().replace(" ", "_"), message or phrase)

    def _read_body(self) -> bytes:
        """The whole body of any request (read even where it is not used, so it is never
        taken for the next request); refuses chunked bodies."""
        if self.headers.get("Transfer-Encoding") is not None:
            raise LengthRequiredError("chunked request bodies are not accepted; send "
                                      "Content-Length")
        try:
            n = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            raise BadRequestError("Content-Length is not a number") from None
        if n < 0:
            raise BadRequestError(f"Content-Length is negative ({n})")
        if n > MAX_BODY:
            raise BadRequestError(f"request body of {n} bytes is larger than {MAX_BODY}")
        try:
            raw = self.rfile.read(n) if n > 0 else b""
        except TimeoutError:
            raise RequestTimeoutError("the request body did not arrive within "
                                      f"{self.timeout:g} s") from None
        if len(raw) < n:
            raise BadRequestError(f"the request body ended after {len(raw)} of {n} bytes")
        return raw

    @staticmethod
    def _body(raw: bytes) -> dict[str, Any]:
        if not raw:
            return {}
        try:
            data = json.loads(raw)
        except (ValueError, UnicodeDecodeError, RecursionError):
            raise BadRequestError("request body is not valid JSON") from None
        if not isinstance(data, dict):
            raise BadRequestError("request body must be a JSON object")
        return data

    def _parts(self) -> list[str]:
        path = urlsplit(self.path).path
        return [unquote(p) for p in path.split("/") if p]

    def _check_origin(self, method: str) -> None:
        """Refuses what a web page of another site could send: a POST that is not JSON
        (only JSON needs the CORS preflight this server never grants) and, on a loopback
        address, a Host header naming another machine (DNS rebinding)."""
        if method == "POST":
            ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
            if ctype != "application/json":
                raise UnsupportedMediaError(
                    f"POST bodies must be sent as application/json, got {ctype or 'none'!r}")
        bound = str(self.server.server_address[0])
        if is_loopback(bound):
            host = (self.headers.get("Host") or "").strip().lower()
            name = host.rsplit("]", 1)[0].lstrip("[") if host.startswith("[") else (
                host.rsplit(":", 1)[0] if host.count(":") == 1 else host)
            if not is_loopback(name):
                raise ForbiddenHostError(f"this server answers requests for {bound} only, "
                                         f"not for host {host!r}")

    def _dispatch(self, method: str) -> None:
        try:
            raw = self._read_body()
            if method not in ("GET", "POST"):
                raise MethodNotAllowedError(f"{method} is not allowed; this server answers "
                                            "GET, HEAD and POST")
            self._check_origin(method)
            body = self._body(raw) if method == "POST" else {}
            self._route(method, self._parts(), body)
        except ElicitError as e:
            self._error(e.status, e.code, str(e))
        except (ValueError, TypeError) as e:  # a uupl InvalidInputError from the model
            self._error(400, "invalid_input", str(e))
        except Exception as e:  # noqa: BLE001 - report, keep serving
            self._error(500, "internal", f"{type(e).__name__}: {e}")

    def do_GET(self) -> None:  # noqa: N802 - stdlib name
        """GET requests."""
        self._dispatch("GET")

    def do_HEAD(self) -> None:  # noqa: N802 - stdlib name
        """HEAD requests (as GET, without a body)."""
        self._dispatch("GET")

    def do_POST(self) -> None:  # noqa: N802 - stdlib name
        """POST requests."""
        self._dispatch("POST")

    def _refuse(self) -> None:
        """Methods of HTTP this server has no use for: a JSON 405."""
        self._dispatch(self.command)

    do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _refuse  # noqa: N815 - stdlib names

    # ------------------------------------------------------------------ routes
    def _route(self, method: str, parts: list[str], body: dict[str, Any]) -> None:
        m = self.server.manager
        if method == "GET" and parts in ([], ["index.html"]):
            self._send(200, page(), "text/html; charset=utf-8")
            return
        if method == "GET" and parts == ["favicon.ico"]:
            self._send(204, b"", "image/x-icon")
            return
        if parts == ["api", "config"] and method == "GET":
            self._json({"task": m.task.public(), "show_map": self.server.show_map,
                        "levels": LEVEL_NAMES, "config": m.config.to_dict()})
            return
        if parts == ["api", "sessions"] and method == "POST":
            resume = body.get("resume", True)
            if not isinstance(resume, bool):
                raise BadRequestError(f"resume must be true or false, got {resume!r}")
            s = m.start(body.get("participant"), resume=resume)
            self._json(s.state())
            return
        if len(parts) < 3 or parts[:2] != ["api", "sessions"]:
            raise NotFoundError(f"no route {method} {urlsplit(self.path).path}")
        s = m.get(parts[2])  # UnknownSessionError (404) for a bad or unknown id
        rest = parts[3:]
        if method == "GET":
            if rest == []:
                self._json(s.state())
            elif rest == ["map"]:
                if not self.server.show_map:
                    raise MapHiddenError("this server does not show the learned function "
                                         "(started with --no-map)")
                self._json(s.learned_map())
            elif len(rest) == 3 and rest[0] == "items" and rest[2] == "image":
                try:
                    k = int(rest[1])
                except ValueError:
                    raise NotFoundError(f"no item {rest[1]!r}") from None
                path, ctype = s.task.image_path(k)
                self._send(200, path.read_bytes(), ctype)
            elif rest == ["background"]:
                path, ctype = s.task.background_path()
                self._send(200, path.read_bytes(), ctype)
            elif len(rest) == 2 and rest[0] == "files" and rest[1] in outputs.FILES:
                if s.state()["phase"] != "done":
                    raise NotFoundError(f"session {s.id} has not finished; no {rest[1]} yet")
                f = s.store.session_dir(s.id) / rest[1]
                if not f.is_file():
                    raise NotFoundError(f"{rest[1]} of session {s.id} is missing")
                self._send(200, f.read_bytes(), _FILE_TYPES[Path(rest[1]).suffix])
            else:
                raise NotFoundError(f"no route GET {urlsplit(self.path).path}")
            return
        if rest == ["calibration"]:
            self._json(s.choose_calibration(body.get("mode")))
        elif rest == ["calibration", "answers"]:
            self._json(s.answer_calibration(body.get("index"), body.get("level")))
        elif rest == ["calibration", "finish"]:
            self._json(s.finish_calibration())
        elif rest == ["answers"]:
            self._json(s.answer(body.get("query"), body.get("choice"), body.get("level")))
        else:
            raise NotFoundError(f"no route POST {urlsplit(self.path).path}")


def make_server(manager: SessionManager, host: str = "127.0.0.1", port: int = 8000,
                show_map: bool = True, quiet: bool = True) -> ElicitServer:
    """A bound (not yet serving) server; ``port=0`` picks a free port."""
    return ElicitServer((host, port), manager, show_map=show_map, quiet=quiet)


def serve_forever(server: ElicitServer) -> int:
    """Prints the URL (and a warning on stderr unless bound to loopback) and serves until
    interrupted."""
    print(f"uupl serve: {server.url}  (data: {server.manager.store.path}; Ctrl-C stops, "
          "sessions resume)", flush=True)
    host = str(server.server_address[0])
    if not is_loopback(host):
        print(f"uupl serve: warning: listening on {host}, not a loopback address. The API "
              "has no authentication: anyone who can reach this port can start sessions "
              "and read or answer every participant's.", file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("stopped; every answer is saved", flush=True)
    finally:
        server.server_close()
    return 0


__all__ = ["MAX_BODY", "REQUEST_TIMEOUT", "ElicitServer", "Handler", "is_loopback",
           "make_server", "page", "serve_forever"]

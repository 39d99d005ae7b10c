"""The web application of ``uupl serve``: one Starlette app, served by uvicorn.

HTTP itself (parsing, keep-alive, backlogs, timeouts, methods) is the server's business.
This module holds the routes, the checks every request passes, and the work split: the
model runs in a worker thread (each session has its own lock, so participants never wait
for each other), and a finished session's output files are written after its last
answer has been acknowledged.

Routes, relative to the app's root (all JSON unless noted; errors are
``{"error": {"code", "message"}}`` with a 4xx status and change nothing):

* ``GET /`` — the participant page; ``GET /admin`` — the researcher's page;
* ``GET /api/config`` — the task, the levels and the study's public texts;
* ``POST /api/sessions`` ``{"participant": "p01", "external": {...}, "key": "..."}`` — a
  new session (open or Prolific enrolment); the reply's ``token`` is the participant's
  link; the same ``key`` (32 random URL-safe characters) sent again gets the same session,
  so a start whose reply was lost can be resent;
* ``GET /api/sessions/<token>`` — the session's state and pending pair or query;
* ``POST /api/sessions/<token>/consent``, ``.../calibration`` ``{"mode"}``,
  ``.../calibration/answers`` ``{"index", "level"}``, ``.../calibration/finish``,
  ``.../answers`` ``{"query", "choice", "level"}``;
* ``GET /api/sessions/<token>/map`` (only with ``show_map``), ``.../items/<k>/image``,
  ``.../background``;
* ``GET /api/admin/sessions``, ``POST /api/admin/links`` ``{"count", "prefix"}``,
  ``GET /api/admin/export.csv``, ``GET /api/admin/sessions/<id>/record.json``,
  ``GET /api/admin/sessions/<id>/files/<name>`` — with ``Authorization: Bearer <admin
  token>`` only.

A session is reached only through its token (32 random URL-safe characters); its id
(``p01-1``) opens nothing. :func:`create_app` builds the app from a :class:`Study` and a
repository, or, called with no arguments (``uvicorn --factory
uupl.elicit.app:create_app``), from the environment: ``UUPL_STUDY`` (a study file),
``UUPL_DATA`` or ``UUPL_DATABASE``, ``UUPL_ALLOWED_HOSTS`` (comma-separated; ``*`` for
any), ``UUPL_BOUND_HOST``.
"""

from __future__ import annotations

import argparse
import contextlib
import hmac
import ipaddress
import json
import logging
import os
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import anyio
from starlette.applications import Starlette
from starlette.background import BackgroundTask
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect, Request
from starlette.responses import Response
from starlette.routing import Route

import uupl
from uupl.elicit import outputs
from uupl.elicit.errors import BadRequestError, ElicitError, NotFoundError
from uupl.elicit.session import LEVEL_NAMES, ElicitationSession, SessionManager
from uupl.elicit.store import TOKEN_RE, Repository, check_participant_id, now, open_store
from uupl.elicit.study import PROLIFIC_KEYS, Study, load_study, study_from_args

LOG = logging.getLogger("uupl.elicit")

#: Largest request body accepted.
MAX_BODY = 64 * 1024
#: Seconds a request body may take to arrive.
BODY_TIMEOUT = 30.0
#: Most participant links one request may make.
MAX_LINKS = 10_000

_FILE_TYPES = {".json": "application/json", ".csv": "text/csv; charset=utf-8",
               ".png": "image/png"}
_HEADERS = {"Cache-Control": "no-store", "X-Content-Type-Options": "nosniff",
            "Referrer-Policy": "no-referrer", "X-Frame-Options": "DENY"}


class UnsupportedMediaError(ElicitError):
    """A POST whose body is not declared as JSON."""

    status = 415
    code = "unsupported_media_type"


class ForbiddenHostError(ElicitError):
    """A request naming a host the server does not answer for."""

    status = 403
    code = "forbidden_host"


class CrossSiteError(ElicitError):
    """A POST sent by a page of another site."""

    status = 403
    code = "cross_site"


class MapHiddenError(ElicitError):
    """The learned map, when the study does not show it."""

    status = 403
    code = "map_hidden"


class ConsentRequiredError(ElicitError):
    """An answer before the participant agreed to the study's consent text."""

    status = 409
    code = "consent_required"


class EnrollmentError(ElicitError):
    """A new session the study's enrolment does not allow."""

    status = 403
    code = "enrollment"


class AdminAuthError(ElicitError):
    """An admin request without the admin token."""

    status = 401
    code = "unauthorized"


class RequestTimeoutError(ElicitError):
    """A body that did not arrive within :data:`BODY_TIMEOUT`."""

    status = 408
    code = "request_timeout"


class BodyTooLargeError(ElicitError):
    """A request body above :data:`MAX_BODY`."""

    status = 413
    code = "body_too_large"


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an IP address, or the name ``localhost``) is on the loopback
    interface: ``127.0.0.0/8`` or ``::1``."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def host_name(header: str) -> str:
    """The name of a ``Host`` header, without its port (``[::1]:80`` -> ``::1``)."""
    h = header.strip().lower()
    if h.startswith("["):
        return h[1:].split("]", 1)[0]
    return h.rsplit(":", 1)[0] if h.count(":") == 1 else h


def _static(name: str) -> bytes:
    return (resources.files("uupl.elicit") / "static" / name).read_bytes()


def _json(data: Any, status: int = 200, background: BackgroundTask | None = None) -> Response:
    try:
        text = json.dumps(data, allow_nan=False)
    except ValueError as e:  # NaN or infinity: a bug here, never invalid JSON out
        return _error(500, "internal", f"the response is not valid JSON ({e})")
    return Response(text, status, headers=_HEADERS, media_type="application/json",
                    background=background)


def _error(status: int, code: str, message: str) -> Response:
    body = json.dumps({"error": {"code": code, "message": message}})
    headers = dict(_HEADERS)
    if status == 405:
        headers["Allow"] = "GET, HEAD, POST"
    if status in (400, 408, 413):  # the rest of the request may be unread or unreadable
        headers["Connection"] = "close"
    return Response(body, status, headers=headers, media_type="application/json")


class ElicitApp:
    """The routes of one study over one repository (see the module's docstring)."""

    def __init__(self, study: Study, store: Repository, allowed_hosts: Sequence[str] = (),
                 bound_host: str = "127.0.0.1") -> None:
        self.study = study
        self.store = store
        self.manager = SessionManager(store, study.task, study.config, seed=study.seed,
                                      per_participant_seeds=study.per_participant_seeds)
        self.any_host = "*" in allowed_hosts
        self.allowed = {h.strip().lower() for h in allowed_hosts if h.strip() and h != "*"}
        self.loopback_only = is_loopback(bound_host) and not self.any_host
        self.admin_token = store.admin_token()
        #: Writes the finished sessions' files away from the requests.
        self.outputs = outputs.OutputQueue()

    # ------------------------------------------------------------------ checks
    def check_host(self, request: Request) -> None:
        """A loopback server answers loopback names only (no DNS rebinding), plus the
        allowed hosts; a server on another address answers its allowed hosts, or any
        host if none is named."""
        header = request.headers.get("host", "")
        name = host_name(header)
        if name in self.allowed or self.any_host:
            return
        if self.loopback_only or self.allowed:
            if self.loopback_only and is_loopback(name):
                return
            raise ForbiddenHostError(f"this server does not answer for host {header!r} "
                                     "(allow it with --allowed-host)")

    def check_post(self, request: Request) -> None:
        """Refuses what a page of another site could send: a body not declared as JSON
        (only JSON needs the CORS preflight this server never grants), or a request whose
        ``Origin`` or ``Sec-Fetch-Site`` says it comes from another site."""
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise UnsupportedMediaError(
                f"POST bodies must be sent as application/json, got {ctype or 'none'!r}")
        if request.headers.get("sec-fetch-site", "").lower() == "cross-site":
            raise CrossSiteError("this request comes from a page of another site")
        origin = request.headers.get("origin")
        if origin is not None and origin != "null":
            name = host_name(origin.split("://", 1)[-1].split("/", 1)[0])
            if name != host_name(request.headers.get("host", "")) and name not in self.allowed:
                raise CrossSiteError(f"this request comes from {origin!r}, another site")

    def check_admin(self, request: Request) -> None:
        """The admin token in ``Authorization: Bearer``, compared in constant time."""
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(
                token.strip().encode(), self.admin_token.encode()):
            raise AdminAuthError("this needs the admin token (Authorization: Bearer ...); "
                                 "`uupl serve` prints it, `uupl admin-token` shows it")

    @staticmethod
    async def body(request: Request) -> dict[str, Any]:
        """The JSON object of a POST body, at most :data:`MAX_BODY` bytes."""
        size = request.headers.get("content-length")
        if size is not None and size.isdigit() and int(size) > MAX_BODY:
            raise BodyTooLargeError(f"request body of {size} bytes is larger than {MAX_BODY}")
        raw = b""
        try:
            with anyio.fail_after(BODY_TIMEOUT):
                async for chunk in request.stream():
                    raw += chunk
                    if len(raw) > MAX_BODY:
                        raise BodyTooLargeError(f"request body is larger than {MAX_BODY} "
                                                "bytes")
        except TimeoutError:
            raise RequestTimeoutError(f"the request body did not arrive within {BODY_TIMEOUT:g}"
                                      " s") from None
        if not raw:
            return {}
        try:
            data = json.loads(raw)
        except (ValueError, UnicodeDecodeError, RecursionError):
            raise BadRequestError("request body is not valid JSON") from None
        if not isinstance(data, dict):
            raise BadRequestError("request body must be a JSON object")
        return data

    # ------------------------------------------------------------------ plumbing
    def route(self, handler: Callable[..., Any], admin: bool = False,
              raw: bool = False) -> Callable[[Request], Awaitable[Response]]:
        """An endpoint: the checks, then ``handler(request-params, body)`` in a worker
        thread; any :class:`ElicitError` becomes its JSON error."""

        async def endpoint(request: Request) -> Response:
            try:
                self.check_host(request)
                body: dict[str, Any] = {}
                if request.method == "POST":
                    self.check_post(request)
                    body = await self.body(request)
                if admin:
                    self.check_admin(request)
                result = await run_in_threadpool(handler, dict(request.path_params), body,
                                                 dict(request.query_params))
                if raw or isinstance(result, Response):
                    return result  # type: ignore[no-any-return]
                background = None
                if isinstance(result, tuple):
                    session, result = result
                    if result.get("phase") == "done" and await run_in_threadpool(
                            session.outputs_missing):
                        # its files are written once the reply is sent
                        background = BackgroundTask(self.outputs.submit, session)
                return _json(result, background=background)
            except ElicitError as e:
                return _error(e.status, e.code, str(e))
            except uupl.InvalidInputError as e:  # the model refused an input
                return _error(400, "invalid_input", str(e))
            except ClientDisconnect:
                return _error(400, "client_disconnected", "the client went away mid-request")

        return endpoint

    def session(self, params: dict[str, Any]) -> ElicitationSession:
        return self.manager.by_token(params["token"])

    def state(self, s: ElicitationSession, st: dict[str, Any] | None = None) -> dict[str, Any]:
        """A session's state as its participant sees it: with the consent status and, at
        the end, the completion code and redirect."""
        st = s.state() if st is None else st
        st["consent_required"] = bool(self.study.consent) and not st["consented"]
        if st["phase"] == "done":
            st["completion"] = self.study.completion()
            st["debrief"] = self.study.debrief
        return st

    # ------------------------------------------------------------------ participant routes
    def config(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        return {"task": self.study.task.public(), "show_map": self.study.show_map,
                "levels": LEVEL_NAMES, "config": self.study.config.to_dict(),
                "study": self.study.public()}

    def start(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        enrollment = self.study.enrollment
        external = body.get("external")
        if enrollment == "links":
            raise EnrollmentError("this study is open through participant links only")
        if external is not None:
            if not isinstance(external, dict) or not all(
                    isinstance(k, str) and isinstance(v, str) and len(v) <= 100
                    for k, v in external.items()) or set(external) - set(PROLIFIC_KEYS):
                raise BadRequestError(f"external must map {', '.join(PROLIFIC_KEYS)} to "
                                      "strings of at most 100 characters")
        participant = body.get("participant")
        if participant is None and external and external.get("PROLIFIC_PID"):
            participant = external["PROLIFIC_PID"]
        if enrollment == "prolific":
            if not external or not external.get("PROLIFIC_PID"):
                raise EnrollmentError("this study is entered from Prolific (the link "
                                      "carries PROLIFIC_PID)")
            participant = external["PROLIFIC_PID"]
        pid = check_participant_id(participant)
        key = body.get("key")  # the page's random key of this start, kept for a resend
        if key is not None and not (isinstance(key, str) and TOKEN_RE.fullmatch(key)):
            raise BadRequestError("key must be 32 letters, digits, '_' or '-'")
        # a new session, or the one of the same Prolific visit or start request; never
        # one found by the participant id alone (SessionExistsError)
        s = self.manager.start(pid, resume=True, external=external or None, exclusive=True,
                               start_key=key)
        return s, {**self.state(s), "token": self.store.session(s.id)["token"]}

    def get_state(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        return s, self.state(s)

    def consent(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        with s.lock:
            if self.store.session(s.id)["consented_at"] is None:
                self.store.update_session(s.id, consented_at=now())
        return s, self.state(s)

    def _consented(self, s: ElicitationSession) -> None:
        if self.study.consent and not s.consented:  # the row recover() has just read
            raise ConsentRequiredError("agree to the consent text first")

    def calibration(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        self._consented(s)
        return s, self.state(s, s.choose_calibration(body.get("mode")))

    def calibration_answer(self, p: dict[str, Any], body: dict[str, Any],
                           q: dict[str, str]) -> Any:
        s = self.session(p)
        self._consented(s)
        return s, self.state(s, s.answer_calibration(body.get("index"), body.get("level")))

    def calibration_finish(self, p: dict[str, Any], body: dict[str, Any],
                           q: dict[str, str]) -> Any:
        s = self.session(p)
        self._consented(s)
        return s, self.state(s, s.finish_calibration())

    def answer(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        self._consented(s)
        return s, self.state(s, s.answer(body.get("query"), body.get("choice"),
                                         body.get("level")))

    def learned_map(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        if not self.study.show_map:
            raise MapHiddenError("this study does not show the learned function")
        return self.session(p).learned_map()

    def image(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Response:
        s = self.session(p)
        try:
            k = int(p["item"])
        except ValueError:
            raise NotFoundError(f"no item {p['item']!r}") from None
        path, ctype = s.task.image_path(k)
        return Response(path.read_bytes(), headers=_HEADERS, media_type=ctype)

    def background(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Response:
        path, ctype = self.session(p).task.background_path()
        return Response(path.read_bytes(), headers=_HEADERS, media_type=ctype)

    # ------------------------------------------------------------------ admin routes
    def admin_sessions(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        return {"study": self.study.title, "sessions": self.manager.overview()}

    def admin_links(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        count, prefix = body.get("count", 1), body.get("prefix", "p")
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_LINKS:
            raise BadRequestError(f"count must be an integer 1..{MAX_LINKS}, got {count!r}")
        return {"links": self.manager.make_links(count, prefix)}

    def admin_export(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Response:
        text = outputs.study_csv(self.store)
        headers = {**_HEADERS, "Content-Disposition": 'attachment; filename="study.csv"'}
        return Response(text, headers=headers, media_type="text/csv; charset=utf-8")

    def admin_record(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        return outputs.session_record(self.store, p["sid"])

    def admin_file(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Response:
        name = p["name"]
        if name not in outputs.FILES:
            raise NotFoundError(f"no file {name!r} (files: {', '.join(outputs.FILES)})")
        s = self.manager.get(p["sid"])
        if s.phase != "done":
            raise NotFoundError(f"session {s.id} has not finished; no {name} yet")
        s.write_outputs(self.outputs.draw)  # done already unless a worker died first
        content = self.store.file(s.id, name)
        if content is None:
            raise NotFoundError(f"{name} of session {s.id} is missing")
        return Response(content, headers=_HEADERS, media_type=_FILE_TYPES[Path(name).suffix])


def create_app(study: Study | None = None, store: Repository | None = None, *,
               allowed_hosts: Sequence[str] = (), bound_host: str = "127.0.0.1") -> GuardedApp:
    """The ASGI app of one study; with no arguments, configured from the environment (see
    the module's docstring), so ``uvicorn --factory uupl.elicit.app:create_app`` and
    every worker of ``uupl serve --workers N`` build the same app."""
    if study is None or store is None:
        env = os.environ
        args = json.loads(env["UUPL_SERVE_ARGS"]) if env.get("UUPL_SERVE_ARGS") else {}
        if study is None:
            if args:  # a worker of `uupl serve --workers N`: the command's own flags
                study = study_from_args(argparse.Namespace(**args))
            elif env.get("UUPL_STUDY"):
                study = load_study(env["UUPL_STUDY"])
            else:
                raise ElicitError("create_app(): set UUPL_STUDY to a study file (or pass a "
                                  "Study)")
        if store is None:
            store = open_store(args.get("data") or env.get("UUPL_DATA") or None,
                               args.get("database") or env.get("UUPL_DATABASE") or None)
        hosts = env.get("UUPL_ALLOWED_HOSTS", "")
        allowed_hosts = [h for h in hosts.split(",") if h.strip()] or allowed_hosts
        bound_host = env.get("UUPL_BOUND_HOST", bound_host)
    app = ElicitApp(study, store, allowed_hosts=allowed_hosts, bound_host=bound_host)
    r = app.route
    page = _static("index.html")
    admin_page = _static("admin.html")

    def html(content: bytes) -> Callable[..., Response]:
        return lambda p, b, q: Response(content, headers=_HEADERS,
                                        media_type="text/html; charset=utf-8")

    routes = [
        Route("/", r(html(page), raw=True), methods=["GET"]),
        Route("/index.html", r(html(page), raw=True), methods=["GET"]),
        Route("/admin", r(html(admin_page), raw=True), methods=["GET"]),
        Route("/favicon.ico", r(lambda p, b, q: Response(b"", 204), raw=True),
              methods=["GET"]),
        Route("/api/config", r(app.config), methods=["GET"]),
        Route("/api/sessions", r(app.start), methods=["POST"]),
        Route("/api/sessions/{token}", r(app.get_state), methods=["GET"]),
        Route("/api/sessions/{token}/consent", r(app.consent), methods=["POST"]),
        Route("/api/sessions/{token}/calibration", r(app.calibration), methods=["POST"]),
        Route("/api/sessions/{token}/calibration/answers", r(app.calibration_answer),
              methods=["POST"]),
        Route("/api/sessions/{token}/calibration/finish", r(app.calibration_finish),
              methods=["POST"]),
        Route("/api/sessions/{token}/answers", r(app.answer), methods=["POST"]),
        Route("/api/sessions/{token}/map", r(app.learned_map), methods=["GET"]),
        Route("/api/sessions/{token}/items/{item}/image", r(app.image, raw=True),
              methods=["GET"]),
        Route("/api/sessions/{token}/background", r(app.background, raw=True),
              methods=["GET"]),
        Route("/api/admin/sessions", r(app.admin_sessions, admin=True), methods=["GET"]),
        Route("/api/admin/links", r(app.admin_links, admin=True), methods=["POST"]),
        Route("/api/admin/export.csv", r(app.admin_export, admin=True, raw=True),
              methods=["GET"]),
        Route("/api/admin/sessions/{sid}/record.json", r(app.admin_record, admin=True),
              methods=["GET"]),
        Route("/api/admin/sessions/{sid}/files/{name}", r(app.admin_file, admin=True,
                                                           raw=True), methods=["GET"]),
    ]

    async def http_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, HTTPException)
        if exc.status_code == 404:
            return _error(404, "not_found", f"no route {request.method} {request.url.path}")
        if exc.status_code == 405:
            return _error(405, "method_not_allowed", f"{request.method} is not allowed here; "
                          "this server answers GET, HEAD and POST")
        return _error(exc.status_code, "http_error", str(exc.detail))

    async def internal(request: Request, exc: Exception) -> Response:
        # the details go to the server's log, not to whoever sent the request
        LOG.error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return _error(500, "internal", "internal error; the server's log has the details")

    @contextlib.asynccontextmanager
    async def lifespan(_: Starlette) -> AsyncIterator[None]:
        yield
        app.outputs.close()
        store.close()

    starlette = Starlette(routes=routes, exception_handlers={HTTPException: http_error,
                                                             Exception: internal},
                          lifespan=lifespan)
    starlette.state.elicit = app
    return GuardedApp(starlette)


class GuardedApp:
    """The ASGI app :func:`create_app` returns: the Starlette app, behind a check that
    refuses a request whose target is not a path (absolute-form ``http://host/...``,
    authority-form ``host:443``, ``*``) before any route sees it. ``state.elicit`` is the
    :class:`ElicitApp`."""

    def __init__(self, app: Starlette) -> None:
        self.app = app
        self.state = app.state

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and not (scope.get("raw_path") or b"/").startswith(b"/"):
            response = _error(400, "bad_request", "the request target must be a path "
                              "(origin form), not an absolute URL")
            await response(scope, receive, send)
            return
        root = scope.get("root_path", "")
        if scope["type"] == "http" and root and (scope["path"] + "/").startswith(root + root
                                                                             + "/"):
            # uvicorn puts root_path before the path, as for a proxy that strips the prefix;
            # a proxy (or a browser) that keeps it would have it twice
            scope = {**scope, "path": scope["path"][len(root):]}
        await self.app(scope, receive, send)


__all__ = ["MAX_BODY", "ElicitApp", "GuardedApp", "create_app", "host_name", "is_loopback"]

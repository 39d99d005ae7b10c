"""The web application of ``uupl serve``: one Starlette app, served by uvicorn.

HTTP itself (parsing, keep-alive, backlogs, timeouts, methods) is the server's business.
This module holds the routes, the checks every request passes (:class:`GuardedApp`: the
target and the ``Host`` before any route; security headers on every response), and the
work split: a request's change (an answer, a choice) is committed in a worker thread by
one conditional statement, so the database decides between workers and hosts; what
follows (model update, next pair or query, the end, the model's snapshot) is prepared
by :class:`Preparer` threads, and the reply waits for it at most :data:`PREPARE_WAIT`;
a finished session's output files are written by a queue thread, its figure in an idle
priority process.

Routes, relative to the app's root (all JSON unless noted; errors are
``{"error": {"code", "message"}}`` with a 4xx status and change nothing):

* ``GET /`` — the participant page; ``GET /admin`` — the researcher's page;
* ``GET /api/config`` — the task, the levels and the study's public texts;
* ``POST /api/sessions`` ``{"participant": "p01", "external": {...}, "key": "..."}`` — a
  new session (open or Prolific enrolment); the reply's ``token`` is the participant's
  link; the same ``key`` (32 random URL-safe characters) sent again gets the same session,
  so a start whose reply was lost can be resent;
* ``GET /api/sessions/<token>`` — the session's state and pending pair or query;
  ``?wait=S`` (0..30 s) holds the request while the next one is being prepared;
* ``POST /api/sessions/<token>/consent``, ``.../calibration`` ``{"mode"}``,
  ``.../calibration/answers`` ``{"index", "level"}``, ``.../calibration/finish``,
  ``.../answers`` ``{"query", "choice", "level"}``; the same request sent again (its
  reply lost) is accepted, another answer to the same pair or query is a 409;
* ``POST /api/sessions/<token>/watched`` ``{"query", "option"}`` — the page played option
  ``"a"`` (or ``"b"``) of the pending query to the end; in a study whose stimulus has
  ``must_watch``, an answer before both are reported is a 409 ``not_watched`` and stores
  nothing (the state's ``pending.watched`` says which are);

A session's state has ``"preparing": true`` when it was sent before its next pair or
query was ready (the change is stored all the same); then ``GET .../<token>?wait=S``
gets it, as the page does.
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
import asyncio
import base64
import contextlib
import hashlib
import hmac
import io
import ipaddress
import json
import logging
import os
import re
import signal
import threading
from collections.abc import AsyncIterator, Awaitable, Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import anyio
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import MutableHeaders
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect, Request
from starlette.responses import Response
from starlette.routing import Route

import uupl
from uupl.elicit import outputs, robot
from uupl.elicit.errors import (
    AlreadyAnsweredError,
    BadRequestError,
    ConsentRequiredError,
    ElicitError,
    EnrollmentError,
    MapHiddenError,
    NotFoundError,
    NotWatchedError,
    QueryNotAskedError,
    RobotOrderError,
    RobotPendingError,
    SchemaError,
    SessionExistsError,
    UnknownSessionError,
    WrongPhaseError,
)
from uupl.elicit.session import LEVEL_NAMES, MAX_INDEX, ElicitationSession, SessionManager
from uupl.elicit.store import Store, open_store
from uupl.elicit.study import Study, StudyFileError, load_study, study_from_args

LOG = logging.getLogger("uupl.elicit")

#: Largest request body accepted.
MAX_BODY = 64 * 1024
#: Seconds a request body may take to arrive.
BODY_TIMEOUT = 30.0
#: Most participant links one request may make.
MAX_LINKS = 10_000
#: Seconds a request that changed a session waits for what follows (the next pair or
#: query, or the end; usually ready in milliseconds) before its reply goes out without
#: it (``"preparing": true``; the page then asks for it with
#: ``GET .../sessions/<token>?wait=S``): an overloaded server still acknowledges every
#: stored answer within about this long.
PREPARE_WAIT = 1.0
#: The longest ``wait`` a state request may ask for.
MAX_WAIT = 30.0
#: Threads per process that prepare what follows the acknowledged answers (mostly
#: waiting for the database; the model's work runs outside the GIL).
PREPARE_THREADS = 8

_FILE_TYPES = {".json": "application/json", ".csv": "text/csv; charset=utf-8",
               ".png": "image/png"}
_HEADERS = {"Cache-Control": "no-store"}
#: Sent with every response (:class:`GuardedApp` adds them; a handler's own win).
SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
    "Cross-Origin-Opener-Policy": "same-origin",
    "Cross-Origin-Resource-Policy": "same-origin",
    "Permissions-Policy": "camera=(), microphone=(), geolocation=(), payment=(), usb=()",
    # everything but the pages: nothing to run, load or frame
    "Content-Security-Policy": "default-src 'none'; frame-ancestors 'none'; base-uri 'none'",
}


class UnsupportedMediaError(ElicitError):
    """A POST whose body is not declared as JSON."""

    code = "unsupported_media_type"


class ForbiddenHostError(ElicitError):
    """A request naming a host the server does not answer for."""

    code = "forbidden_host"


class CrossSiteError(ElicitError):
    """A POST sent by a page of another site."""

    code = "cross_site"


class AdminAuthError(ElicitError):
    """An admin request without the admin token."""

    code = "unauthorized"


class RobotAuthError(ElicitError):
    """A robot request without the study's robot token."""

    code = "unauthorized"


class RequestTimeoutError(ElicitError):
    """A body that did not arrive within :data:`BODY_TIMEOUT`."""

    code = "request_timeout"


class BodyTooLargeError(ElicitError):
    """A request body above :data:`MAX_BODY`."""

    code = "body_too_large"


#: The HTTP status of each error class: the one place where an error of the study
#: becomes a status code (looked up along the class's ancestors; 400 for the rest).
HTTP_STATUS: dict[type[ElicitError], int] = {
    UnknownSessionError: 404,
    NotFoundError: 404,
    QueryNotAskedError: 409,
    AlreadyAnsweredError: 409,
    SessionExistsError: 409,
    WrongPhaseError: 409,
    ConsentRequiredError: 409,
    EnrollmentError: 403,
    MapHiddenError: 403,
    ForbiddenHostError: 403,
    CrossSiteError: 403,
    AdminAuthError: 401,
    RobotAuthError: 401,
    RobotOrderError: 409,
    RobotPendingError: 409,
    NotWatchedError: 409,
    RequestTimeoutError: 408,
    BodyTooLargeError: 413,
    UnsupportedMediaError: 415,
    SchemaError: 500,
}


def http_status(error: ElicitError) -> int:
    """The status code of ``error`` (:data:`HTTP_STATUS`)."""
    for cls in type(error).__mro__:
        if cls in HTTP_STATUS:
            return HTTP_STATUS[cls]
    return 400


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


def _json(data: Any, status: int = 200) -> Response:
    try:
        text = json.dumps(data, allow_nan=False)
    except ValueError as e:  # NaN or infinity: a bug here, never invalid JSON out
        return _error(500, "internal", f"the response is not valid JSON ({e})")
    return Response(text, status, headers=_HEADERS, media_type="application/json")


def _error(status: int, code: str, message: str) -> Response:
    body = json.dumps({"error": {"code": code, "message": message}})
    headers = dict(_HEADERS)
    if status == 405:
        headers["Allow"] = "GET, HEAD, POST"
    if status in (400, 408, 413):  # the rest of the request may be unread or unreadable
        headers["Connection"] = "close"
    return Response(body, status, headers=headers, media_type="application/json")


def page_csp(html: bytes) -> str:
    """The Content-Security-Policy of a page of ours: its own inline scripts (by their
    SHA-256) and nothing else runs; styles may be inline; images, video and audio, and
    requests, go to this server only; no plug-ins, frames, forms elsewhere or ``<base>``."""
    hashes = " ".join(
        "'sha256-" + base64.b64encode(hashlib.sha256(m.group(1)).digest()).decode() + "'"
        for m in re.finditer(rb"<script>(.*?)</script>", html, re.DOTALL))
    return (f"default-src 'none'; script-src {hashes or chr(39) + 'none' + chr(39)}; "
            "style-src 'unsafe-inline'; img-src 'self' data: blob:; media-src 'self'; "
            "connect-src 'self'; "
            "form-action 'self'; base-uri 'none'; frame-ancestors 'none'")


@dataclass
class _Job:
    session: ElicitationSession
    future: Future[dict[str, Any]] = field(default_factory=Future)
    started: bool = False


class Preparer:
    """Prepares what follows a session's acknowledged request (the next calibration pair
    or query, or the end: :meth:`ElicitationSession.prepare`) and stores the model's
    snapshots, on :data:`PREPARE_THREADS` threads of its own, so neither sits on the
    request path (a request waits for the run at most :data:`PREPARE_WAIT`). One run per
    session covers every request that came before it started; a request after that gets
    a run of its own (behind the session's lock). A finished session goes to ``after``
    (the output queue)."""

    def __init__(self, threads: int = PREPARE_THREADS,
                 after: Callable[[ElicitationSession, dict[str, Any]], None] | None = None
                 ) -> None:
        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="uupl-prepare")
        self._jobs: dict[str, _Job] = {}
        self._lock = threading.Lock()
        #: Called with each prepared session and its state.
        self.after = after

    def submit(self, session: ElicitationSession,
               running: bool = False) -> Future[dict[str, Any]]:
        """The run that will prepare ``session``: a new one unless one has not started
        (or, with ``running``, for a request that changed nothing, unless one is under
        way at all)."""
        with self._lock:
            job = self._jobs.get(session.id)
            if job is not None and (running or not job.started):
                return job.future
            job = _Job(session)
            self._jobs[session.id] = job
            self._pool.submit(self._run, job)
            return job.future

    def busy(self, session_id: str) -> bool:
        """Whether a run for the session is queued or running."""
        with self._lock:
            return session_id in self._jobs

    def _run(self, job: _Job) -> None:
        with self._lock:
            job.started = True
        st = None
        try:
            st = job.session.prepare()
            try:  # stored before the run counts as done, so a reply never races it
                job.session.save_snapshots()
            except Exception:  # noqa: BLE001 - made again from the answers when needed
                LOG.warning("session %s: storing the model's snapshots failed",
                            job.session.id, exc_info=True)
            job.future.set_result(st)
        except BaseException as e:  # noqa: BLE001 - the request that waits reports it
            job.future.set_exception(e)
        finally:
            with self._lock:
                if self._jobs.get(job.session.id) is job:
                    del self._jobs[job.session.id]
        if st is not None and self.after is not None:
            try:
                self.after(job.session, st)
            except Exception:  # noqa: BLE001 - the next start writes the files
                LOG.warning("session %s: queueing its files failed", job.session.id,
                            exc_info=True)

    def close(self) -> None:
        """Finishes the runs already submitted, then stops the threads."""
        self._pool.shutdown(wait=True)


@dataclass
class Then:
    """A handler's result: the state of ``session`` once what follows is prepared (at
    most ``wait`` seconds; ``force``: prepare even if nothing seems missing, after a
    change), with ``extra`` keys."""

    session: ElicitationSession
    force: bool = True
    #: ``None``: :data:`PREPARE_WAIT`.
    wait: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class Poll:
    """A handler's result: a long poll, ``fetch()`` (in a worker thread) until it returns
    something or ``wait`` seconds pass, sleeping between tries on the event loop, so a
    waiting request holds no worker thread; the reply is ``{key: what fetch returned}``."""

    fetch: Callable[[], list[Any]]
    wait: float
    key: str
    every: float = 0.2

    async def run(self) -> dict[str, Any]:
        """The poll's reply."""
        end = asyncio.get_running_loop().time() + self.wait
        while True:
            got = await run_in_threadpool(self.fetch)
            left = end - asyncio.get_running_loop().time()
            if got or left <= 0:
                return {self.key: got}
            await asyncio.sleep(min(self.every, left))


class ElicitApp:
    """The routes of one study over one repository (see the module's docstring)."""

    def __init__(self, study: Study, store: Store, allowed_hosts: Sequence[str] = (),
                 bound_host: str = "127.0.0.1", pilot: bool = False,
                 new_version: bool = False) -> None:
        check_study_version(store, study, new_version)
        self.study = study
        self.store = store
        self.manager = SessionManager.for_study(store, study, pilot=pilot)
        self.any_host = "*" in allowed_hosts
        self.allowed = {h.strip().lower() for h in allowed_hosts if h.strip() and h != "*"}
        self.loopback_only = is_loopback(bound_host) and not self.any_host
        self.admin_token = store.admin_token()
        self.robot_token = store.robot_token()
        #: Writes the finished sessions' files away from the requests.
        self.outputs = outputs.OutputQueue()
        #: Prepares what follows acknowledged requests, away from the requests; a
        #: session it ends goes to :attr:`outputs`.
        self.preparer = Preparer(after=self._prepared)

    def _prepared(self, session: ElicitationSession, st: dict[str, Any]) -> None:
        if st["phase"] == "done":
            self.outputs.submit(session)
            self.manager.session_finished()  # a population snapshot may be due

    def write_missing_outputs(self) -> None:
        """Queues every finished session whose files are not all stored (a worker or
        server killed before it wrote them), so none is left without them."""
        try:
            missing = self.manager.sessions_missing_outputs()
        except Exception:  # noqa: BLE001 - the next start tries again
            LOG.warning("could not list the sessions without output files", exc_info=True)
            return
        if missing:
            LOG.info("writing the output files of %d finished sessions", len(missing))
        for sid in missing:
            try:
                self.outputs.submit(self.manager.get(sid, recover=False))
            except Exception:  # noqa: BLE001 - e.g. a database gone meanwhile
                LOG.warning("session %s: could not queue its output files", sid,
                            exc_info=True)

    def close(self) -> None:
        """A clean stop: finishes what is being prepared, writes every queued session's
        files, stops the drawing process, releases the database."""
        self.preparer.close()
        self.outputs.close()
        self.store.close()

    # ------------------------------------------------------------------ checks
    def check_host(self, header: str) -> None:
        """A loopback server answers loopback names only (no DNS rebinding), plus the
        allowed hosts; a server on another address answers its allowed hosts, or any
        host if none is named. Checked before any route (:class:`GuardedApp`), so no
        answer, redirect or error page goes to a host the server does not answer for."""
        name = host_name(header)
        if name in self.allowed or self.any_host:
            return
        if self.loopback_only or self.allowed:
            if self.loopback_only and is_loopback(name):
                return
            raise ForbiddenHostError(f"this server does not answer for host "
                                     f"{header[:100]!r} (allow it with --allowed-host)")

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

    def check_robot(self, request: Request) -> None:
        """The robot token in ``Authorization: Bearer``, compared in constant time."""
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(
                token.strip().encode(), self.robot_token.encode()):
            raise RobotAuthError("this needs the study's robot token (Authorization: Bearer "
                                 "...); `uupl robot-token` shows it")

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
        try:  # a lone surrogate ("\\ud800") is valid JSON but no text: no file could hold it
            json.dumps(data, ensure_ascii=False).encode("utf-8")
        except UnicodeEncodeError:
            raise BadRequestError("request body holds a lone surrogate escape (\\ud800 .. "
                                  "\\udfff without its pair), which is not text") from None
        return data

    # ------------------------------------------------------------------ plumbing
    def route(self, handler: Callable[..., Any], admin: bool = False,
              raw: bool = False, robot: bool = False
              ) -> Callable[[Request], Awaitable[Response]]:
        """An endpoint: the checks, then ``handler(request-params, body, query)`` in a
        worker thread; a :class:`Then` result becomes the session's state once prepared;
        any :class:`ElicitError` becomes its JSON error."""

        async def endpoint(request: Request) -> Response:
            try:
                body: dict[str, Any] = {}
                if request.method == "POST":
                    self.check_post(request)
                    body = await self.body(request)
                if admin:
                    self.check_admin(request)
                if robot:
                    self.check_robot(request)
                result = await run_in_threadpool(handler, dict(request.path_params), body,
                                                 dict(request.query_params))
                if isinstance(result, Poll):
                    result = await result.run()
                if raw or isinstance(result, Response):
                    return result  # type: ignore[no-any-return]
                if isinstance(result, Then):
                    st = await self.settle(result)
                    if st["phase"] == "done":
                        self.outputs.submit(result.session)  # written unless they are
                    result = {**self.state(st), **result.extra}
                return _json(result)
            except ElicitError as e:
                return _error(http_status(e), e.code, str(e))
            except uupl.InvalidInputError as e:  # the model refused an input
                return _error(400, "invalid_input", str(e))
            except ClientDisconnect:
                return _error(400, "client_disconnected", "the client went away mid-request")

        return endpoint

    async def settle(self, then: Then) -> dict[str, Any]:
        """The session's state once what follows is prepared by :attr:`preparer`, or after
        ``then.wait`` seconds as the database holds it (``preparing`` then says so)."""
        s = then.session
        wait = PREPARE_WAIT if then.wait is None else then.wait
        st = None
        if not then.force and not self.preparer.busy(s.id):
            st = await run_in_threadpool(s.current_state)
            if not st["preparing"] and not st["warning"]:
                return st  # a failed step is tried again by any later request
        job = asyncio.wrap_future(self.preparer.submit(s, running=not then.force))
        job.add_done_callback(lambda f: f.cancelled() or f.exception())  # seen, even late
        try:
            return await asyncio.wait_for(asyncio.shield(job), wait)
        except asyncio.TimeoutError:
            pass
        except Exception:  # noqa: BLE001 - the records stand: show them
            LOG.error("session %s: preparing what follows failed", s.id, exc_info=True)
        if st is None or wait > 0:
            st = await run_in_threadpool(s.current_state)
        return st

    def session(self, params: dict[str, Any]) -> ElicitationSession:
        """The session of the request's token (what follows is the preparer's)."""
        return self.manager.by_token(params["token"], recover=False)

    def state(self, st: dict[str, Any]) -> dict[str, Any]:
        """A session's state as its participant sees it: with the consent status and, at
        the end, the completion code and redirect."""
        st["consent_required"] = bool(self.study.consent) and not st["consented"]
        if st["phase"] == "done":
            st["completion"] = self.study.completion()
            st["debrief"] = self.study.debrief
        elif st["phase"] == "declined":
            st["declined"] = self.study.declined()
        return st

    # ------------------------------------------------------------------ participant routes
    def config(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        return {"task": self.study.task.public(), "show_map": self.study.show_map,
                "levels": LEVEL_NAMES, "config": self.study.config.to_dict(),
                "study": self.study.public()}

    def start(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        # a new session, or the one of the same Prolific visit or start request; what
        # follows (the configured calibration choice, the first pair or query) is
        # prepared at once
        s = self.manager.enroll(body.get("participant"), body.get("external"), body.get("key"))
        return Then(s, extra={"token": s.token})

    def get_state(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        wait = None
        if "wait" in q:
            try:
                wait = float(q["wait"])
            except ValueError:
                wait = -1.0
            if not 0 <= wait <= MAX_WAIT:  # NaN too
                raise BadRequestError(f"wait must be a number of seconds 0..{MAX_WAIT:g}, "
                                      f"got {q['wait'][:20]!r}")
        return Then(self.session(p), force=False, wait=wait)

    def consent(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        s.consent()  # the first time wins
        return Then(s, force=False)

    def calibration(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        s.submit_calibration_choice(body.get("mode"))
        return Then(s)

    def calibration_answer(self, p: dict[str, Any], body: dict[str, Any],
                           q: dict[str, str]) -> Any:
        s = self.session(p)
        s.submit_calibration_answer(body.get("index"), body.get("level"))
        return Then(s)

    def calibration_finish(self, p: dict[str, Any], body: dict[str, Any],
                           q: dict[str, str]) -> Any:
        s = self.session(p)
        s.submit_finish_calibration()
        return Then(s)

    def answer(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        s.submit_answer(body.get("query"), body.get("choice"), body.get("level"))
        return Then(s)

    def responses(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        s.submit_questions(body.get("step"), body.get("answers"))
        return Then(s)

    def decline(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        s.decline()
        return Then(s, force=False)

    def admin_report(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Response:
        # the study report (`uupl report`) of every non-pilot, non-excluded session, zipped
        import tempfile
        import zipfile

        from uupl.report import build_report

        with tempfile.TemporaryDirectory(prefix="uupl-report-") as tmp:
            out = Path(tmp) / "report"
            build_report(self.store, out)
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted(out.rglob("*")):
                    if f.is_file():
                        z.write(f, f.relative_to(out.parent).as_posix())
        headers = {**_HEADERS, "Content-Disposition": 'attachment; filename="report.zip"'}
        return Response(buf.getvalue(), headers=headers, media_type="application/zip")

    def watched(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        return self.session(p).report_watched(body.get("query"), body.get("option"))

    def replay(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        s = self.session(p)
        s.request_replay(body.get("query"))
        return Then(s, force=False)

    def _robot_jobs(self) -> list[dict[str, Any]]:
        jobs = []
        # nothing is performed in front of a person who has not agreed to the study
        for sid, query in self.store.robot_pending(consented=self.manager.needs_consent):
            s = self.manager.get(sid, recover=False)
            late = s._robot_state(query)["late"]
            if late:
                LOG.warning("session %s: the robot has not performed query %d", sid,
                            query.idx)
            jobs.append({"session": sid, "query": query.idx,
                         "a": s.task.option(query.za, query.item_a),
                         "b": s.task.option(query.zb, query.item_b),
                         "performed": {"a": query.performed_a_at is not None,
                                       "b": query.performed_b_at is not None},
                         "replays": query.replays, "late": late})
        return jobs

    def robot_pending(self, p: dict[str, Any], body: dict[str, Any],
                      q: dict[str, str]) -> Any:
        if self.study.robot is None:
            raise NotFoundError("this study has no robot ([robot] in the study file)")
        # the wait is on the event loop: a waiting robot holds no worker thread
        return Poll(self._robot_jobs, robot.wait_seconds(q.get("wait", 0)), "pending")

    def robot_performed(self, p: dict[str, Any], body: dict[str, Any],
                        q: dict[str, str]) -> Any:
        if self.study.robot is None:
            raise NotFoundError("this study has no robot ([robot] in the study file)")
        option = body.get("option")
        if option not in ("a", "b"):
            raise BadRequestError(f"option must be 'a' or 'b', got {str(option)[:20]!r}")
        try:
            index = int(p["query"])
        except ValueError:
            raise NotFoundError(f"no query {p['query'][:20]!r}") from None
        if not 0 <= index <= MAX_INDEX:  # no query, and more than the database binds
            raise NotFoundError(f"no query {p['query'][:20]!r}")
        s = self.manager.get(p["sid"], recover=False)
        s.check_consent()
        if not self.store.mark_performed(s.id, index, str(option)):
            raise AlreadyAnsweredError(f"query {index} of session {s.id} is not waiting "
                                       "(answered, or not asked)")
        return {"session": s.id, "query": index, "option": option}

    def admin_exclude(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Any:
        excluded = body.get("excluded", True)
        if not isinstance(excluded, bool):
            raise BadRequestError(f"excluded must be true or false, got {excluded!r}")
        self.store.set_excluded(p["sid"], excluded)
        if self.manager.populations is not None:  # a snapshot without it may be due
            self.manager.populations.poke()
        return {"session": p["sid"], "excluded": excluded}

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

    def stimulus(self, p: dict[str, Any], body: dict[str, Any], q: dict[str, str]) -> Response:
        s = self.session(p)
        try:
            index = int(p["query"])
        except ValueError:
            raise NotFoundError(f"no query {p['query'][:20]!r}") from None
        try:
            path, ctype = s.stimulus_file(index, p["side"])
        except NotFoundError as e:
            LOG.warning("stimulus of session %s, query %s, option %s: %s", s.id, index,
                        p["side"], e)
            raise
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
        content = s.output_file(name)
        if content is None:
            raise NotFoundError(f"{name} of session {s.id} is missing")
        return Response(content, headers=_HEADERS, media_type=_FILE_TYPES[Path(name).suffix])


def check_study_version(store: Store, study: Study, new_version: bool = False) -> None:
    """Refuses a study file whose content differs from the one the database's sessions
    were started under (:class:`~uupl.elicit.study.StudyFileError`), unless
    ``new_version``: then its ``version`` must differ from theirs, so every export row
    tells the two apart. Sessions started from command-line flags carry no hash and
    are not compared."""
    if study.file_hash is None:
        return
    stored = store.study_versions()
    others = [(v, h, n) for v, h, n in stored if h is not None and h != study.file_hash]
    if not others or any(h == study.file_hash for _, h, _ in stored):
        return  # the database's only content, or a version started before
    seen = ", ".join(f"version {v!r} ({n} session{'s' if n != 1 else ''})"
                     for v, _, n in others)
    if not new_version:
        raise StudyFileError(
            f"{store.describe()} holds sessions of another content of this study ({seen});"
            " give --new-version to start a new version (change `version` in the file), "
            "or serve the file those sessions were started under")
    if any(v == study.version for v, _, _ in others):
        raise StudyFileError(
            f"the study file changed but its version is still {study.version!r}, as in "
            f"{store.describe()}; set a new `version` in the file")


def create_app(study: Study | None = None, store: Store | None = None, *,
               allowed_hosts: Sequence[str] = (), bound_host: str = "127.0.0.1",
               pilot: bool = False, new_version: bool = False) -> GuardedApp:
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
        pilot = pilot or bool(args.get("pilot")) or env.get("UUPL_PILOT") == "1"
        new_version = new_version or bool(args.get("new_version"))
    app = ElicitApp(study, store, allowed_hosts=allowed_hosts, bound_host=bound_host,
                    pilot=pilot, new_version=new_version)
    r = app.route
    page = _static("index.html")
    admin_page = _static("admin.html")

    def html(content: bytes) -> Callable[..., Response]:
        headers = {**_HEADERS, "Content-Security-Policy": page_csp(content)}
        return lambda p, b, q: Response(content, headers=headers,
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
        Route("/api/sessions/{token}/responses", r(app.responses), methods=["POST"]),
        Route("/api/sessions/{token}/decline", r(app.decline), methods=["POST"]),
        Route("/api/sessions/{token}/replay", r(app.replay), methods=["POST"]),
        Route("/api/sessions/{token}/watched", r(app.watched), methods=["POST"]),
        Route("/api/robot/pending", r(app.robot_pending, robot=True), methods=["GET"]),
        Route("/api/robot/sessions/{sid}/queries/{query}/performed",
              r(app.robot_performed, robot=True), methods=["POST"]),
        Route("/api/sessions/{token}/map", r(app.learned_map), methods=["GET"]),
        Route("/api/sessions/{token}/items/{item}/image", r(app.image, raw=True),
              methods=["GET"]),
        Route("/api/sessions/{token}/stimulus/{query}/{side}", r(app.stimulus, raw=True),
              methods=["GET"]),
        Route("/api/sessions/{token}/background", r(app.background, raw=True),
              methods=["GET"]),
        Route("/api/admin/sessions", r(app.admin_sessions, admin=True), methods=["GET"]),
        Route("/api/admin/links", r(app.admin_links, admin=True), methods=["POST"]),
        Route("/api/admin/export.csv", r(app.admin_export, admin=True, raw=True),
              methods=["GET"]),
        Route("/api/admin/report.zip", r(app.admin_report, admin=True, raw=True),
              methods=["GET"]),
        Route("/api/admin/sessions/{sid}/record.json", r(app.admin_record, admin=True),
              methods=["GET"]),
        Route("/api/admin/sessions/{sid}/exclude", r(app.admin_exclude, admin=True),
              methods=["POST"]),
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
        if os.environ.get("UUPL_SUPERVISOR_PID"):  # a worker of `uupl serve --workers N`:
            # stop (SIGTERM: close the port, finish, end) once the supervisor is gone
            outputs.watch_parent(int(os.environ["UUPL_SUPERVISOR_PID"]),
                                 lambda: os.kill(os.getpid(), signal.SIGTERM))
        # the files of sessions that finished before a crash, in the background
        threading.Thread(target=app.write_missing_outputs, name="uupl-outputs-backlog",
                         daemon=True).start()
        # a population snapshot due from sessions that finished while no server ran
        app.manager.session_finished()
        yield
        # a clean stop: what is being prepared, then every queued file, is finished first
        await run_in_threadpool(app.close)

    starlette = Starlette(routes=routes, exception_handlers={HTTPException: http_error,
                                                             Exception: internal},
                          lifespan=lifespan)
    starlette.state.elicit = app
    return GuardedApp(starlette, app)


class GuardedApp:
    """The ASGI app :func:`create_app` returns: the Starlette app, behind the checks every
    request passes before any route (or Starlette's own redirects and errors) sees it: a
    target that is a path (not absolute-form ``http://host/...``, authority-form
    ``host:443`` or ``*``: 400), and a ``Host`` the server answers for (403). Every
    response gets :data:`SECURITY_HEADERS` (a page keeps its own Content-Security-Policy).
    ``state.elicit`` is the :class:`ElicitApp`."""

    def __init__(self, app: Starlette, elicit: ElicitApp) -> None:
        self.app = app
        self.elicit = elicit
        self.state = app.state

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_guarded(message: Any) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in SECURITY_HEADERS.items():
                    headers.setdefault(name, value)
            await send(message)

        response = None
        if not (scope.get("raw_path") or b"/").startswith(b"/"):
            response = _error(400, "bad_request", "the request target must be a path "
                              "(origin form), not an absolute URL")
        else:
            host = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"host"), "")
            try:
                self.elicit.check_host(host)
            except ForbiddenHostError as e:
                response = _error(http_status(e), e.code, str(e))
        if response is not None:
            await response(scope, receive, send_guarded)
            return
        root = scope.get("root_path", "")
        if scope["type"] == "http" and root and (scope["path"] + "/").startswith(root + root
                                                                             + "/"):
            # uvicorn puts root_path before the path, as for a proxy that strips the prefix;
            # a proxy (or a browser) that keeps it would have it twice
            scope = {**scope, "path": scope["path"][len(root):]}
        await self.app(scope, receive, send_guarded)


__all__ = ["MAX_BODY", "ElicitApp", "GuardedApp", "create_app", "host_name", "is_loopback"]

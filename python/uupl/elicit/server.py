"""Serving the app (:mod:`uupl.elicit.app`) with uvicorn: one process, or ``workers``
processes sharing one listening socket (and, for a real study, one PostgreSQL database).

uvicorn parses HTTP (h11), keeps the listen backlog at 2048 and closes idle keep-alive
connections after :data:`KEEP_ALIVE` seconds. What it leaves open, and
:class:`DeadlineH11Protocol` adds:

* a deadline on request headers: :data:`HEADER_TIMEOUT` seconds from accepting a
  connection (a client that sends nothing is closed then) or, on a kept-alive one, from
  a request's first byte, to its last header line; then ``408`` and the connection
  closed;
* a deadline on a body the app does not read (a GET's, or one answered early):
  :data:`KEEP_ALIVE` seconds after the reply, then the connection is closed;
* a cap on open connections per process (:func:`connection_cap`: at most
  :data:`MAX_CONNECTIONS`, and well inside the file-descriptor limit): a connection
  beyond it first closes the longest idle one (silent, or kept alive between requests),
  and is refused with ``503`` only if every connection is busy with a request, so no
  crowd of silent sockets can use up the descriptors and take the server offline.

Bodies have their own deadline in the app. Log records of warning level and above pass
:class:`LogRateLimit` (each kind at most :data:`LOG_PER_KIND` per :data:`LOG_WINDOW`
seconds, all kinds at most :data:`LOG_TOTAL`; then one line says how many were left
out), so no client can fill a disk with tracebacks. With ``--workers N``, each worker
watches the supervisor (:func:`watch_supervisor`) and stops, closing the port, when the
supervisor is gone, even killed with SIGKILL.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from typing import Any

import h11
from uvicorn.config import LOGGING_CONFIG, Config
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.server import Server
from uvicorn.supervisors import Multiprocess

from uupl.elicit.app import check_study_version, create_app, is_loopback
from uupl.elicit.outputs import watch_parent

try:
    import resource
except ImportError:  # pragma: no cover - not on Windows: no descriptor limit to mind
    resource = None  # type: ignore[assignment]

#: Seconds from accepting a connection, or from a later request's first byte, to the
#: end of the request's headers.
HEADER_TIMEOUT = 10.0
#: Seconds an idle keep-alive connection stays open.
KEEP_ALIVE = 5
#: Seconds a shutdown waits for requests in flight.
GRACEFUL = 10
#: Most connections one process keeps open (fewer if the descriptor limit is low).
MAX_CONNECTIONS = 1000
#: The listen backlog (fewer if the descriptor limit is low).
BACKLOG = 2048
#: File descriptors kept free of connections: the database's (an SQLite connection
#: holds three), the log's, the pipes of the drawing process.
FD_RESERVE = 96
#: Log records of one kind (logger, level, message) let through per window.
LOG_PER_KIND = 10
#: Log records of any kind let through per window.
LOG_TOTAL = 100
#: Seconds of a log window.
LOG_WINDOW = 60.0

_TIMEOUT_REPLY = (
    b'{"error": {"code": "request_timeout", "message": "the request headers did not '
    b'arrive within the deadline"}}')
_BUSY_REPLY = (
    b'{"error": {"code": "too_many_connections", "message": "the server has as many '
    b'connections open as it takes; try again in a moment"}}')


def _reply(status: bytes, body: bytes, extra: bytes = b"") -> bytes:
    return (b"HTTP/1.1 " + status + b"\r\nContent-Type: application/json\r\n"
            b"X-Content-Type-Options: nosniff\r\nCache-Control: no-store\r\n" + extra
            + b"Connection: close\r\nContent-Length: " + str(len(body)).encode()
            + b"\r\n\r\n" + body)


def _room() -> int | None:
    """Descriptors free for connections under the soft ``RLIMIT_NOFILE`` (``None``: no
    limit)."""
    if resource is None:
        return None
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    return None if soft == resource.RLIM_INFINITY else max(0, soft - FD_RESERVE)


def connection_cap() -> int:
    """Connections one process keeps open: :data:`MAX_CONNECTIONS`, or half the
    descriptors the limit leaves beside :data:`FD_RESERVE` (the other half is for the
    connections accepted in one go before the cap is applied to them,
    :func:`accept_backlog`)."""
    room = _room()
    return MAX_CONNECTIONS if room is None else max(8, min(MAX_CONNECTIONS, room // 2))


def accept_backlog() -> int:
    """The listen backlog, which is also how many connections the event loop accepts in
    one go: :data:`BACKLOG`, or fewer, so that a burst of them on top of
    :func:`connection_cap` open ones (twice over, before the evicted ones are closed)
    still fits under the descriptor limit."""
    room = _room()
    return BACKLOG if room is None else max(8, min(BACKLOG, room // 4))


def raise_fd_limit() -> None:
    """Raises the soft descriptor limit to the hard one (at most 65536), as far as the
    process may: more connections fit before any is refused."""
    if resource is None:
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = 65536 if hard == resource.RLIM_INFINITY else min(hard, 65536)
    if soft != resource.RLIM_INFINITY and soft < want:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
        except (ValueError, OSError):
            pass


class DeadlineH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a header deadline from accept and a connection cap
    (see the module)."""

    _header_timer: Any = None
    _linger_timer: Any = None
    #: Since when the connection has had no request in progress (loop time).
    idle_since = 0.0
    #: Whether the connection has sent any byte.
    spoke = False

    def connection_made(self, transport: Any) -> None:
        """Counts the connection; beyond the cap, closes the longest idle one or refuses
        this one (503); then starts the header deadline."""
        super().connection_made(transport)
        self.idle_since = self.loop.time()
        if len(self.connections) > connection_cap() and not self._evict_idle():
            transport.write(_reply(b"503 Service Unavailable", _BUSY_REPLY,
                                   b"Retry-After: 1\r\n"))
            transport.close()
            return
        self._header_timer = self.loop.call_later(HEADER_TIMEOUT, self._headers_late)

    def _idle(self) -> bool:
        return ((self.cycle is None or self.cycle.response_complete)
                and self.conn.their_state is h11.IDLE and not self.conn.trailing_data[0]
                and not self.transport.is_closing())

    def _evict_idle(self) -> bool:
        """Closes the connection that has been idle longest (one that never sent a byte
        first); returns whether there was one."""
        idle = [c for c in self.connections if c is not self and isinstance(
            c, DeadlineH11Protocol) and c._idle()]
        if not idle:
            return False
        victim = min(idle, key=lambda c: (c.spoke, c.idle_since))
        victim.transport.close()
        return True

    def data_received(self, data: bytes) -> None:
        """Feeds h11, then keeps the deadline running while a request's headers are
        incomplete (started at accept, or at a later request's first byte) and stops it
        once they are in."""
        self.spoke = True
        super().data_received(data)
        waiting = self.conn.their_state is h11.IDLE and self.conn.trailing_data[0]
        if waiting and self._header_timer is None:
            self._header_timer = self.loop.call_later(HEADER_TIMEOUT, self._headers_late)
        elif not waiting and self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None
        if self._linger_timer is not None and self.conn.their_state is not h11.SEND_BODY:
            # the unread body is in, and the next request may follow: from here it has
            # the header deadline, as from accept
            self._linger_timer.cancel()
            self._linger_timer = None
            if self._header_timer is None:
                self._header_timer = self.loop.call_later(HEADER_TIMEOUT, self._headers_late)

    def on_response_complete(self) -> None:
        """Marks the connection idle from now on; if the request's body is still coming
        (a body the app did not read: a GET's, or one answered early), gives the rest
        :data:`KEEP_ALIVE` seconds and then closes the connection (each byte of it stops
        uvicorn's keep-alive timer, and a connection in a request is never idle for the
        cap, so a trickle held it open for good)."""
        self.idle_since = self.loop.time()
        super().on_response_complete()
        if (self.conn.their_state is h11.SEND_BODY and not self.transport.is_closing()
                and self._linger_timer is None):
            self._linger_timer = self.loop.call_later(KEEP_ALIVE, self._body_late)

    def _body_late(self) -> None:
        self._linger_timer = None
        if self.conn.their_state is h11.SEND_BODY and not self.transport.is_closing():
            self.transport.close()

    def connection_lost(self, exc: Exception | None) -> None:
        """Stops the deadlines with the connection."""
        for name in ("_header_timer", "_linger_timer"):
            timer = getattr(self, name)
            if timer is not None:
                timer.cancel()
                setattr(self, name, None)
        super().connection_lost(exc)

    def _headers_late(self) -> None:
        self._header_timer = None
        if self.conn.their_state is not h11.IDLE or self.transport.is_closing():
            return
        if self.conn.trailing_data[0]:  # a request begun and not finished: say why
            self.transport.write(_reply(b"408 Request Timeout", _TIMEOUT_REPLY))
        self.transport.close()  # one that never sent a byte just goes


class LogRateLimit(logging.Filter):
    """Lets at most :data:`LOG_PER_KIND` records of one kind (logger, level, message
    template) and :data:`LOG_TOTAL` in all through per :data:`LOG_WINDOW` seconds, for
    records of warning level and above (an access log, which ``--log`` asks for, passes
    untouched). The first record let through after some were left out says how many."""

    def __init__(self, name: str = "") -> None:
        super().__init__(name)
        self._lock = threading.Lock()
        self._window = time.monotonic()
        self._counts: dict[tuple[str, int, str], int] = {}
        self._total = 0
        self._dropped = 0

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        seen = getattr(record, "_uupl_let_through", None)
        if seen is not None:  # the same record at another handler: the same answer
            return bool(seen)
        key = (record.name, record.levelno, str(record.msg)[:200])
        with self._lock:
            now = time.monotonic()
            if now - self._window >= LOG_WINDOW:
                self._window, self._counts, self._total = now, {}, 0
            n = self._counts.get(key, 0)
            ok = n < LOG_PER_KIND and self._total < LOG_TOTAL
            self._counts[key] = n + 1
            if ok:
                self._total += 1
                dropped, self._dropped = self._dropped, 0
            else:
                self._dropped += 1
        record._uupl_let_through = ok
        if ok and dropped:
            record.msg = (f"{record.msg} [{dropped} log records like this or others left "
                          f"out before this one: at most {LOG_PER_KIND} of a kind and "
                          f"{LOG_TOTAL} in all per {LOG_WINDOW:g} s]")
        return ok


def log_config(log: bool = False) -> dict[str, Any]:
    """uvicorn's logging configuration with :class:`LogRateLimit` on every handler, and a
    root handler, so that asyncio's and the app's records pass it too."""
    cfg = copy.deepcopy(LOGGING_CONFIG)
    cfg["filters"] = {"limit": {"()": "uupl.elicit.server.LogRateLimit"}}
    for handler in cfg["handlers"].values():
        handler["filters"] = ["limit"]
    cfg["root"] = {"handlers": ["default"], "level": "INFO" if log else "WARNING"}
    return cfg


def watch_supervisor(pid: int) -> None:
    """In a worker of ``uupl serve --workers N``: stop (SIGTERM: close the port, finish
    the requests in flight and the queued files, end) once the supervisor ``pid`` is no
    longer this process's parent, i.e. it died, even by SIGKILL."""
    watch_parent(pid, lambda: os.kill(os.getpid(), signal.SIGTERM))


def uvicorn_config(app: Any, host: str = "127.0.0.1", port: int = 8000, workers: int = 1,
                   root_path: str = "", log: bool = False) -> Config:
    """The uvicorn configuration every ``uupl serve`` uses."""
    return Config(app, host=host, port=port, workers=workers, http=DeadlineH11Protocol,
                  ws="none", lifespan="on", root_path=root_path, factory=isinstance(app, str),
                  timeout_keep_alive=KEEP_ALIVE, timeout_graceful_shutdown=GRACEFUL,
                  access_log=log, log_level="info" if log else "warning",
                  log_config=log_config(log), backlog=accept_backlog(), proxy_headers=False,
                  server_header=False)


def bind(host: str, port: int) -> socket.socket:
    """A listening socket (``port=0`` picks a free one), IPv6 for an address with ``:``."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(accept_backlog())
    sock.set_inheritable(True)
    return sock


def url_of(sock: socket.socket, root_path: str = "") -> str:
    """The address of a bound socket, to open in a browser."""
    host, port = sock.getsockname()[:2]
    base = f"http://[{host}]:{port}" if ":" in str(host) else f"http://{host}:{port}"
    return base + root_path.rstrip("/") + "/"


class BackgroundServer:
    """The app served by uvicorn in a thread of this process (tests, notebooks):
    ``with BackgroundServer(app) as s: ... s.url``."""

    def __init__(self, app: Any, host: str = "127.0.0.1", port: int = 0,
                 root_path: str = "") -> None:
        self.sock = bind(host, port)
        self.server = Server(uvicorn_config(app, host=host, root_path=root_path))
        self.url = url_of(self.sock, root_path)
        self.thread = threading.Thread(target=self.server.run,
                                       kwargs={"sockets": [self.sock]}, daemon=True)

    def start(self) -> BackgroundServer:
        """Starts serving and waits until it accepts connections."""
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the server did not start")
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        """Stops serving (requests in flight finish first)."""
        self.server.should_exit = True
        self.thread.join(timeout=30)
        self.sock.close()

    def __enter__(self) -> BackgroundServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def serve(args: argparse.Namespace) -> int:
    """``uupl serve``: prints the URL and the admin link, then serves until Ctrl-C."""
    from uupl.elicit.store import open_store
    from uupl.elicit.study import study_from_args

    study = study_from_args(args)  # errors here, before anything listens
    raise_fd_limit()
    store = open_store(args.data, args.database)
    check_study_version(store, study, bool(getattr(args, "new_version", False)))
    allowed = list(args.allowed_host or [])
    env = {"UUPL_SERVE_ARGS": json.dumps(vars(args), default=str),
           "UUPL_ALLOWED_HOSTS": ",".join(allowed), "UUPL_BOUND_HOST": args.host}
    sock = bind(args.host, args.port)
    url = url_of(sock, args.root_path)
    print(f"uupl serve: {url}  (records: {store.describe()}; {args.workers} worker"
          f"{'s' if args.workers > 1 else ''}; Ctrl-C stops, sessions resume)", flush=True)
    print(f"uupl serve: admin page {url}admin#token={store.admin_token()}", flush=True)
    if not is_loopback(args.host) and not allowed:
        print(f"uupl serve: warning: listening on {args.host} and answering any Host name; "
              "name yours with --allowed-host", file=sys.stderr, flush=True)
    try:
        if args.workers == 1:
            app = create_app(study, store, allowed_hosts=allowed, bound_host=args.host,
                             pilot=bool(getattr(args, "pilot", False)),
                             new_version=bool(getattr(args, "new_version", False)))
            Server(uvicorn_config(app, args.host, sock.getsockname()[1], 1, args.root_path,
                                  args.log)).run(sockets=[sock])
        else:
            store.close()
            os.environ.update(env, UUPL_SUPERVISOR_PID=str(os.getpid()))
            config = uvicorn_config("uupl.elicit.app:create_app", args.host,
                                    sock.getsockname()[1], args.workers, args.root_path,
                                    args.log)
            Multiprocess(config, sockets=[sock]).run()
    except KeyboardInterrupt:
        pass
    finally:
        sock.close()
    print("uupl serve: stopped; every answer is saved", flush=True)
    return 0


__all__ = ["BACKLOG", "GRACEFUL", "HEADER_TIMEOUT", "KEEP_ALIVE", "MAX_CONNECTIONS",
           "BackgroundServer", "DeadlineH11Protocol", "LogRateLimit", "accept_backlog", "bind",
           "connection_cap", "log_config", "raise_fd_limit", "serve", "url_of",
           "uvicorn_config", "watch_supervisor"]

"""Serving the app (:mod:`uupl.elicit.app`) with uvicorn: one process, or ``workers``
processes sharing one listening socket (and, for a real study, one PostgreSQL database).

uvicorn parses HTTP (h11), keeps the listen backlog at 2048 and closes idle keep-alive
connections after :data:`KEEP_ALIVE` seconds. One thing it leaves open is a client that
sends its request headers slowly, byte by byte: :class:`DeadlineH11Protocol` gives every
request :data:`HEADER_TIMEOUT` seconds from its first byte to its last header line, then
answers ``408`` and closes the connection. Bodies have their own deadline in the app.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import threading
import time
from typing import Any

import h11
from uvicorn.config import Config
from uvicorn.protocols.http.h11_impl import H11Protocol
from uvicorn.server import Server
from uvicorn.supervisors import Multiprocess

from uupl.elicit.app import create_app, is_loopback

#: Seconds from a request's first byte to the end of its headers.
HEADER_TIMEOUT = 10.0
#: Seconds an idle keep-alive connection stays open.
KEEP_ALIVE = 5
#: Seconds a shutdown waits for requests in flight.
GRACEFUL = 10

_TIMEOUT_REPLY = (
    b'{"error": {"code": "request_timeout", "message": "the request headers did not '
    b'arrive within the deadline"}}')


class DeadlineH11Protocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on request headers (see the module)."""

    _header_timer: Any = None

    def data_received(self, data: bytes) -> None:
        """Feeds h11, then starts the deadline while a request's headers are incomplete
        and stops it once they are in."""
        super().data_received(data)
        waiting = self.conn.their_state is h11.IDLE and self.conn.trailing_data[0]
        if waiting and self._header_timer is None:
            self._header_timer = self.loop.call_later(HEADER_TIMEOUT, self._headers_late)
        elif not waiting and self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def connection_lost(self, exc: Exception | None) -> None:
        """Stops the deadline with the connection."""
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None
        super().connection_lost(exc)

    def _headers_late(self) -> None:
        self._header_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            self.transport.write(
                b"HTTP/1.1 408 Request Timeout\r\nContent-Type: application/json\r\n"
                b"Connection: close\r\nContent-Length: " + str(len(_TIMEOUT_REPLY)).encode()
                + b"\r\n\r\n" + _TIMEOUT_REPLY)
            self.transport.close()


def uvicorn_config(app: Any, host: str = "127.0.0.1", port: int = 8000, workers: int = 1,
                   root_path: str = "", log: bool = False) -> Config:
    """The uvicorn configuration every ``uupl serve`` uses."""
    return Config(app, host=host, port=port, workers=workers, http=DeadlineH11Protocol,
                  ws="none", lifespan="on", root_path=root_path, factory=isinstance(app, str),
                  timeout_keep_alive=KEEP_ALIVE, timeout_graceful_shutdown=GRACEFUL,
                  access_log=log, log_level="info" if log else "warning",
                  proxy_headers=False, server_header=False)


def bind(host: str, port: int) -> socket.socket:
    """A listening socket (``port=0`` picks a free one), IPv6 for an address with ``:``."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(2048)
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
    store = open_store(args.data, args.database)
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
            app = create_app(study, store, allowed_hosts=allowed, bound_host=args.host)
            Server(uvicorn_config(app, args.host, sock.getsockname()[1], 1, args.root_path,
                                  args.log)).run(sockets=[sock])
        else:
            store.close()
            os.environ.update(env)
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


__all__ = ["GRACEFUL", "HEADER_TIMEOUT", "KEEP_ALIVE", "BackgroundServer",
           "DeadlineH11Protocol", "bind", "serve", "url_of", "uvicorn_config"]

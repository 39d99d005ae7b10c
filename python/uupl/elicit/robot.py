"""The robot in the loop: for in-person studies where a robot performs option A and then
option B in front of the participant before they answer.

A study file with ``[robot]`` makes every query wait for the robot: the participant's
page says which option the robot is showing, enables the answer once both are done, and
offers "show both again"; an answer sent before that is refused (409 ``robot_pending``)
and changes nothing. The robot's controller speaks plain HTTP with the study's robot
token (``uupl robot-token``; ``Authorization: Bearer <token>``), which opens the robot
routes and nothing else:

- ``GET /api/robot/pending?wait=S`` waits up to ``S`` seconds (at most 30) for work and
  returns ``{"pending": [{"session", "query", "a", "b", "performed": {"a", "b"},
  "replays"}]}``: every pending query whose options are not both performed since it was
  shown or a replay was asked for, oldest first; ``a`` and ``b`` are the options in the
  study's raw units (``x``, and ``item``/``name`` for items).
- ``POST /api/robot/sessions/<session>/queries/<query>/performed`` with ``{"option":
  "a"}`` (then ``"b"``) records that the robot performed it (B before A is a 409
  ``robot_order``; sent again, the first report's time is kept; 409 once the query is
  answered or its session has ended).

Nothing is lost when a robot disconnects or restarts: what it has performed is stored,
and the next ``pending`` call hands it the rest. A query not performed within ``timeout``
seconds of being shown is reported as late on the page ("please tell the experimenter")
and in the server's log; the participant can still wait, and the pair is shown again on
request. :class:`RobotClient` is a small Python client; any language with HTTP works (a
ROS node, say, with ``curl``-like calls).
"""

from __future__ import annotations

import json
import math
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from uupl.elicit.errors import ElicitError

#: The longest a ``pending`` request waits for work, seconds.
MAX_ROBOT_WAIT = 30.0


@dataclass(frozen=True)
class RobotSettings:
    """A study's ``[robot]`` table."""

    #: Whether answers wait for the robot to perform both options.
    required: bool = True
    #: Seconds after a query is shown before the page says the robot is late.
    timeout: float = 120.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timeout) and 1 <= self.timeout <= 86_400):
            raise ElicitError(f"robot.timeout must be 1..86400 seconds, got {self.timeout}")


class RobotClientError(ElicitError):
    """The server refused a robot request (the message is the server's)."""


class RobotClient:
    """A robot controller's side of ``/api/robot``: wait for a pair, perform it, say so.

    >>> client = RobotClient("http://127.0.0.1:8000/", "TOKEN")  # doctest: +SKIP
    >>> for job in client.pending(wait=10):                      # doctest: +SKIP
    ...     for side in ("a", "b"):
    ...         perform(job[side])                               # the robot moves
    ...         client.performed(job["session"], job["query"], side)
    """

    def __init__(self, base_url: str, token: str, timeout: float = 60.0) -> None:
        self.base = base_url.rstrip("/") + "/"
        self.token = token
        self.timeout = timeout

    def _call(self, method: str, path: str, body: Any = None,
              timeout: float | None = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method, headers={
            "Authorization": f"Bearer {self.token}", "Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=timeout or self.timeout) as r:
                return json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            try:
                msg = json.loads(e.read())["error"]["message"]
            except (ValueError, KeyError, TypeError):
                msg = f"HTTP {e.code}"
            raise RobotClientError(f"{method} {path}: {e.code} {msg}") from None

    def pending(self, wait: float = 10.0) -> list[dict[str, Any]]:
        """The pairs waiting for the robot (waits up to ``wait`` seconds for one)."""
        out = self._call("GET", f"api/robot/pending?wait={wait:g}", timeout=wait + 30)
        return list(out["pending"])

    def performed(self, session: str, query: int, option: str) -> None:
        """Says that the robot performed ``option`` (``"a"`` or ``"b"``) of a query."""
        self._call("POST", f"api/robot/sessions/{session}/queries/{query}/performed",
                   {"option": option})

    def run(self, perform: Callable[[dict[str, Any], str, dict[str, Any]], None],
            stop: Callable[[], bool] = lambda: False, wait: float = 5.0) -> int:
        """Serves pairs until ``stop()``: for each, ``perform(option, side, job)`` for
        A, then B, each followed by :meth:`performed` (an option already performed is
        skipped, so a restarted robot continues where it stopped). Returns how many
        options it performed."""
        done = 0
        while not stop():
            for job in self.pending(wait):
                for side in ("a", "b"):
                    if job["performed"][side] or stop():
                        continue
                    perform(job[side], side, job)
                    try:
                        self.performed(job["session"], job["query"], side)
                        done += 1
                    except RobotClientError:
                        break  # answered meanwhile (or the session ended): next job
        return done


def wait_seconds(value: object) -> float:
    """``?wait=`` of a robot request: seconds in ``0 .. MAX_ROBOT_WAIT``."""
    try:
        w = float(str(value))
    except ValueError:
        w = -1.0
    if not 0 <= w <= MAX_ROBOT_WAIT:  # NaN too
        raise ElicitError(f"wait must be a number of seconds 0..{MAX_ROBOT_WAIT:g}, got "
                          f"{str(value)[:20]!r}")
    return w


def poll(fetch: Callable[[], list[Any]], wait: float, every: float = 0.2) -> list[Any]:
    """``fetch()`` until it returns something or ``wait`` seconds pass."""
    end = time.monotonic() + wait
    while True:
        got = fetch()
        if got or time.monotonic() >= end:
            return got
        time.sleep(every)


__all__ = ["MAX_ROBOT_WAIT", "RobotClient", "RobotClientError", "RobotSettings", "poll",
           "wait_seconds"]

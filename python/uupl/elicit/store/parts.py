"""A model's population prior stored once: a model JSON split into the small text a
snapshot row keeps and the prior it names by digest (table ``model_parts``).

A model that starts from a population prior (``[session] population``) carries the
prior in its kernel, ``{"kind": "population", "deviation": ..., <prior>, "weight": ...}``:
the population's summary of the shared function on inducing points
(:data:`PRIOR_FIELDS`: ``population_scale``, ``shared``, ``dim``, ``inducing``,
``chol``, ``mean_weights``, ``reduction``, ``rank``), the same in every model started
from one population snapshot and most of the file's bytes. Only ``deviation`` (the
participant's own scale) and ``weight`` (``alpha``) are fitted per participant.

:func:`split_model` cuts the prior's members out of the JSON *text* and puts one member
``"$model_part": "<digest>"`` in their place, so what a row keeps is still JSON; the
part's body is those members as one JSON object (``{<members>}``) and its digest the
SHA-256 of the body's bytes. :func:`join_model` puts the body's members back in place of
that member. Both work on the text itself (a JSON reader only finds where each member
begins and ends), never on re-serialised values, so ``join_model(*split_model(t))`` is
``t`` byte for byte, whatever the writer's float format; and since the model file writes
a prior one way (fixed member order, shortest round-trip floats), every model started
from one snapshot yields the same body and digest. A text without a population kernel
(or one whose prior members are not side by side) is kept whole.
"""

from __future__ import annotations

import hashlib
import json
import re
import threading
from collections import OrderedDict
from collections.abc import Iterator
from typing import NamedTuple

from uupl.elicit.errors import ElicitError

#: The members of a population kernel that are the population's, not the participant's.
PRIOR_FIELDS = frozenset({"population_scale", "shared", "dim", "inducing", "chol",
                          "mean_weights", "reduction", "rank"})
#: The member a stored model has in place of its prior.
REFERENCE_KEY = "$model_part"
#: Part bodies a store keeps in memory (each one population snapshot's prior).
CACHED_PARTS = 16

_DECODER = json.JSONDecoder()
_SPACE = re.compile(r"[ \t\n\r]*")


class Member(NamedTuple):
    """One member of a JSON object in a text: its key and where it lies."""

    key: str
    #: Index of the key's opening quote.
    start: int
    #: Index of the value's first character.
    value: int
    #: Index just past the value.
    end: int


class Split(NamedTuple):
    """A model JSON as a store keeps it."""

    #: The text a row keeps: the model, its prior replaced by a reference (or whole).
    text: str
    #: The digest of the prior's part, or ``None`` (nothing cut out).
    digest: str | None
    #: The part's body (``{<the prior's members>}``), or ``None``.
    body: str | None


def _skip(text: str, i: int) -> int:
    m = _SPACE.match(text, i)
    return i if m is None else m.end()


def iter_members(text: str, i: int) -> Iterator[Member]:
    """The members of the JSON object that begins at ``text[i]`` (``{``), in order, each
    read as it is reached. :class:`ValueError` if it is not one."""
    if text[i:i + 1] != "{":
        raise ValueError(f"no JSON object at {i}")
    i = _skip(text, i + 1)
    if text[i:i + 1] == "}":
        return
    while True:
        if text[i:i + 1] != '"':
            raise ValueError(f"no key at {i}")
        start = i
        key, i = json.decoder.scanstring(text, i + 1)  # type: ignore[attr-defined]
        i = _skip(text, i)
        if text[i:i + 1] != ":":
            raise ValueError(f"no ':' at {i}")
        value = _skip(text, i + 1)
        _, end = _DECODER.raw_decode(text, value)
        yield Member(key, start, value, end)
        i = _skip(text, end)
        if text[i:i + 1] == "}":
            return
        if text[i:i + 1] != ",":
            raise ValueError(f"no ',' or '}}' at {i}")
        i = _skip(text, i + 1)


def _population_object(text: str, i: int) -> list[Member] | None:
    """The members of the first population kernel in the object at ``text[i]`` (it, or
    an object inside it, depth first), or ``None``. Members after the one holding it
    are not read (the model file has its kernel near the start)."""
    ms: list[Member] = []
    it = iter_members(text, i)
    for m in it:
        ms.append(m)
        if m.key == "kind" and _DECODER.raw_decode(text, m.value)[0] == "population":
            ms.extend(it)
            return ms
        if text[m.value] == "{" and (found := _population_object(text, m.value)):
            return found
    return None


def digest_of(body: str) -> str:
    """The content address of a part: the SHA-256 of its body's UTF-8 bytes, in hex."""
    return hashlib.sha256(body.encode()).hexdigest()


def split_model(text: str) -> Split:
    """``text`` (a model JSON) with its population prior cut out (see the module docs),
    or whole if it has none. Never fails: text that is no JSON object is kept whole."""
    try:
        start = _skip(text, 0)
        ms = _population_object(text, start) if text[start:start + 1] == "{" else None
    except (ValueError, IndexError):
        return Split(text, None, None)
    if ms is None:
        return Split(text, None, None)
    flags = [m.key in PRIOR_FIELDS for m in ms]
    if True not in flags or any(m.key == REFERENCE_KEY for m in ms):
        return Split(text, None, None)
    first = flags.index(True)
    last = len(flags) - 1 - flags[::-1].index(True)
    if not all(flags[first:last + 1]):  # the prior's members are not side by side
        return Split(text, None, None)
    a, b = ms[first].start, ms[last].end
    body = "{" + text[a:b] + "}"
    digest = digest_of(body)
    return Split(f'{text[:a]}"{REFERENCE_KEY}":"{digest}"{text[b:]}', digest, body)


def join_model(text: str, digest: str | None, body: str | None) -> str:
    """The model JSON that :func:`split_model` made ``(text, digest, body)`` from: ``text``
    itself when ``digest`` is ``None``. :class:`ElicitError` if the part is missing, is
    not the one named, or ``text`` holds no reference to it (the store is damaged)."""
    if digest is None:
        return text
    if body is None:
        raise ElicitError(f"model part {digest} is not stored")
    if digest_of(body) != digest:
        raise ElicitError(f"model part {digest} does not match its digest")
    try:
        ms = _population_object(text, _skip(text, 0))
    except (ValueError, IndexError):
        ms = None
    ref = next((m for m in ms or [] if m.key == REFERENCE_KEY), None)
    if ref is None or _DECODER.raw_decode(text, ref.value)[0] != digest:
        raise ElicitError(f"a stored model names model part {digest} but holds no "
                          "reference to it")
    return text[:ref.start] + body[1:-1] + text[ref.end:]


class PartCache:
    """What one store knows of ``model_parts``: the digests it has seen stored (a part
    never changes and is never deleted, so those need not be sent again) and the
    bodies it read last (at most :data:`CACHED_PARTS`). Thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stored: set[str] = set()
        self._bodies: OrderedDict[str, str] = OrderedDict()

    def is_stored(self, digest: str) -> bool:
        """Whether the part is known to be in the database."""
        with self._lock:
            return digest in self._stored

    def stored(self, digest: str, body: str) -> None:
        """Records that the part is in the database (after its transaction committed)."""
        with self._lock:
            self._stored.add(digest)
            self._bodies[digest] = body
            self._bodies.move_to_end(digest)
            while len(self._bodies) > CACHED_PARTS:
                self._bodies.popitem(last=False)

    def body(self, digest: str) -> str | None:
        """The part's body if it is in memory."""
        with self._lock:
            body = self._bodies.get(digest)
            if body is not None:
                self._bodies.move_to_end(digest)
            return body

    def clear(self) -> None:
        """Forgets everything (the database was changed behind the store's back)."""
        with self._lock:
            self._stored.clear()
            self._bodies.clear()

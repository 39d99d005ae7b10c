"""The population prior in a study: ``[population]`` in the study file.

A study with ``[population]`` starts each new participant's model from
:class:`uupl.Population` fitted to the finished sessions of the same study
(``docs/population.md`` for the model), once ``min_sessions`` have finished, and builds a
new one after every ``refresh`` more::

    [population]
    min_sessions = 5      # finished sessions before the first prior (at least 2)
    refresh = 5           # a new snapshot once this many more have finished
    condition = "LV"      # a study with [[conditions]]: the one condition it serves
    timeout = 120         # seconds a build may take before it is given up
    enabled = true        # false: the table is kept but no prior is built or used

**Snapshots.** Each built population is a *snapshot* stored in the study's database
(:meth:`~uupl.elicit.store.Store.add_population`): the ids of the sessions it was fitted
from, in a fixed order, under the next version number of its scope. Each session's cold
model (a session that itself started from a prior contributes a cold model refitted
from its stored answers, since a population is fitted to cold models) is stored once,
the first time a snapshot uses it (:meth:`~uupl.elicit.store.Store.population_models`),
and never changes, so a snapshot's row holds only its session ids and report, and every
snapshot naming a session rebuilds from the same model. A build stores the models it
computed first and fits the ones then stored (another worker's, if it stored one
first), so the fitted prior is exactly the one a rebuild gives. A new session
records the newest snapshot in its configuration (:attr:`SessionConfig.population`),
and a model rebuilt from the stored answers, by this worker after a restart or by
another one, starts from that snapshot, rebuilt from the same stored models (the fit is
deterministic), never from a newer one. Two workers that build the same version at once
store it once (the database's key decides); every worker reads snapshots from the
database, so all of them give a new session the same prior.

**Off the request path.** :class:`PopulationBuilder` builds on a thread of its own
after a session finishes (and when the server starts), at most one build at a time per
worker, time-boxed by ``timeout``; a build that fails or times out is logged and the
study goes on with the snapshot it had (or the cold model).

**In the terminal.** ``uupl elicit`` on a study with ``[population]`` builds a due
snapshot with the same builder before it starts a new session and after a session
finishes (:meth:`PopulationBuilder.build_now`, on its own thread and time-boxed alike;
the person is told), so a terminal session starts from the newest stored prior, as a
session the server starts does, and sessions finished in the terminal count for the
next snapshot of the server and of the terminal alike.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import Any

import numpy as np

import uupl
from uupl.elicit.errors import ElicitError
from uupl.elicit.store import Store

LOG = logging.getLogger("uupl.elicit")

#: The keys of ``[population]`` and their TOML types.
POPULATION_KEYS: dict[str, type] = {"enabled": bool, "min_sessions": int, "refresh": int,
                                    "condition": str, "timeout": float}
#: The longest build ``timeout`` a study may set, in seconds.
MAX_TIMEOUT = 3600.0


@dataclass(frozen=True)
class PopulationSettings:
    """A study's ``[population]`` table (see the module's docstring)."""

    #: Finished sessions before the first prior is built (at least 2).
    min_sessions: int = 5
    #: More finished sessions before the next snapshot is built.
    refresh: int = 5
    #: The condition whose trials start from the prior (a study with conditions), or
    #: ``None`` for a study of one trial per session.
    condition: str | None = None
    #: Seconds a build may take before it is given up (logged; the study goes on).
    timeout: float = 120.0
    #: ``False``: nothing is built or used (the table kept for later).
    enabled: bool = True

    def __post_init__(self) -> None:
        for name, low in (("min_sessions", 2), ("refresh", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= 100_000:
                raise ElicitError(f"population.{name} must be an integer in {low}..100000, "
                                  f"got {v!r}")
        t = self.timeout
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) \
                or not 0 < t <= MAX_TIMEOUT:
            raise ElicitError(f"population.timeout must be a number of seconds in "
                              f"(0, {MAX_TIMEOUT:g}], got {t!r}")
        if not isinstance(self.enabled, bool):
            raise ElicitError(f"population.enabled must be true or false, got "
                              f"{self.enabled!r}")
        if self.condition is not None and (not isinstance(self.condition, str)
                                           or not self.condition):
            raise ElicitError(f"population.condition must be a condition's name, got "
                              f"{self.condition!r}")

    @property
    def scope(self) -> str:
        """The snapshots' scope in the store: the condition's name, or ``""``."""
        return self.condition or ""


# A worker's populations rebuilt from stored snapshots, by (database, scope, version):
# snapshots never change, so each is rebuilt at most once per process.
_BUILT: dict[tuple[str, str, int], uupl.Population] = {}
_BUILT_LOCK = threading.Lock()
_BUILT_MAX = 64


def fit(models: Iterable[str]) -> uupl.Population:
    """The population of stored cold models (their JSON), always fitted alike, so every
    worker rebuilds a snapshot to the same prior."""
    return uupl.Population.from_models([uupl.PreferenceModel.from_json(m) for m in models])


def population_of(store: Store, scope: str, version: int) -> uupl.Population:
    """Snapshot ``version`` of ``scope`` as a :class:`uupl.Population`, rebuilt from the
    stored models once per process (:class:`ElicitError` if it is not stored: a session
    never falls back to another prior)."""
    key = (store.describe(), scope, int(version))
    with _BUILT_LOCK:
        pop = _BUILT.get(key)
    if pop is not None:
        return pop
    rec = store.population(scope, version)
    if rec is None or not rec.models:
        raise ElicitError(f"population snapshot {version} of {scope or 'the study'!r} is "
                          f"not in {store.describe()}")
    pop = fit(rec.models)
    _remember(key, pop)
    return pop


def _remember(key: tuple[str, str, int], pop: uupl.Population) -> None:
    with _BUILT_LOCK:
        if len(_BUILT) >= _BUILT_MAX:
            _BUILT.clear()
        _BUILT[key] = pop


def report_json(pop: uupl.Population) -> dict[str, Any]:
    """:attr:`uupl.Population.report` as JSON-ready data."""
    return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
            for k, v in pop.report.items()}


class PopulationBuilder:
    """Builds a study's population snapshots from its finished sessions, on a thread of
    its own (:meth:`poke`), and says which snapshot a new session starts from
    (:meth:`current`)."""

    def __init__(self, store: Store, settings: PopulationSettings) -> None:
        self.store = store
        self.settings = settings
        self._lock = threading.Lock()
        self._running = False
        self._again = False
        self._thread: threading.Thread | None = None

    def current(self) -> int | None:
        """The newest stored snapshot's version (what a new session starts from), or
        ``None``: not enough finished sessions yet, or disabled. A snapshot fitted to a
        session the experimenter has since excluded is passed over (the next build
        leaves that session out, :meth:`due`): the newest one without it, else none."""
        if not self.settings.enabled:
            return None
        rec = self.store.population(self.settings.scope, models=False)
        if rec is None:
            return None
        excluded = self.store.excluded_sessions()
        if not excluded & set(rec.sessions):
            return rec.version
        clean = [r.version for r in self.store.populations()
                 if r.scope == self.settings.scope and not excluded & set(r.sessions)]
        return max(clean, default=None)

    def poke(self) -> None:
        """Checks, on the builder's thread, whether a new snapshot is due and builds it
        (returns at once; a poke during a build makes the build look again after it)."""
        if not self.settings.enabled:
            return
        with self._lock:
            if self._running:
                self._again = True
                return
            self._running = True
            self._thread = threading.Thread(target=self._loop, name="uupl-population",
                                            daemon=True)
            self._thread.start()

    def wait(self, timeout: float | None = None) -> None:
        """Waits for the builder's thread (tests, a clean stop)."""
        t = self._thread
        if t is not None:
            t.join(timeout)

    def build_now(self) -> int | None:
        """Builds the due snapshot, if one is, on the caller's thread (``uupl elicit``,
        which has no server to build it in the background): :meth:`refresh`, with its
        timeout, its failures logged as the background build logs them. Returns the
        version stored, or ``None`` (none due, disabled, failed or timed out)."""
        if not self.settings.enabled:
            return None
        try:
            return self.refresh()
        except Exception:  # noqa: BLE001 - logged; new sessions keep what there is
            LOG.warning("could not build the population prior; new sessions start "
                        "from the newest stored one (or cold)", exc_info=True)
            return None

    def _loop(self) -> None:
        try:
            while True:
                try:
                    self.refresh()
                except Exception:  # noqa: BLE001 - logged; new sessions keep what there is
                    LOG.warning("could not build the population prior; new sessions start "
                                "from the newest stored one (or cold)", exc_info=True)
                with self._lock:
                    if not self._again:
                        self._running = False
                        return
                    self._again = False
        finally:
            with self._lock:
                self._running = False

    def sources(self) -> list[str]:
        """The finished sessions a snapshot is fitted from: done, neither pilot nor
        excluded, of the study's scope (a study of one trial, or with the condition in
        its plan), in the order they finished."""
        out = []
        for r in self.store.sessions():
            if r.phase != "done" or r.pilot or r.excluded:
                continue
            one_trial = r.steps == 1 and self.settings.condition is None
            if self.settings.condition is None:
                if one_trial and self.store.session(r.id).plan is None:
                    out.append(r.id)
            elif any(t.condition == self.settings.condition and t.model_json is not None
                     for t in self.store.trials(r.id)):
                out.append(r.id)
        finished = {r.id: r.finished_at or "" for r in self.store.sessions()}
        return sorted(out, key=lambda sid: (finished[sid], sid))

    def due(self) -> tuple[list[str], int] | None:
        """The sessions of the next snapshot and its version, if one is due."""
        sources = self.sources()
        latest = self.store.population(self.settings.scope, models=False)
        if latest is None:
            if len(sources) < self.settings.min_sessions:
                return None
            return sources, 1
        # a session excluded since the latest snapshot leaves the next one (due now)
        eligible, had = set(sources), set(latest.sessions)
        kept = [s for s in latest.sessions if s in eligible]
        new = [s for s in sources if s not in had]
        if len(new) < self.settings.refresh and len(kept) == len(latest.sessions):
            return None
        if len(kept) + len(new) < self.settings.min_sessions:
            return None
        return [*kept, *new], latest.version + 1

    def refresh(self) -> int | None:
        """Builds and stores the next snapshot if one is due (time-boxed by the
        settings' ``timeout``); returns its version, or ``None`` if none was due or it
        timed out (logged)."""
        due = self.due()
        if due is None:
            return None
        sessions, version = due
        pool = ThreadPoolExecutor(1, thread_name_prefix="uupl-population-fit")
        try:
            future = pool.submit(self._build, sessions)
            try:
                _, pop = future.result(timeout=self.settings.timeout)
            except FutureTimeout:
                LOG.warning("the population prior from %d sessions took more than %gs; "
                            "given up (new sessions keep the prior they had)",
                            len(sessions), self.settings.timeout)
                return None
        finally:
            pool.shutdown(wait=False)
        stored = self.store.add_population(self.settings.scope, version, sessions,
                                           report_json(pop))
        if stored:
            _remember((self.store.describe(), self.settings.scope, version), pop)
            LOG.info("population prior %d built from %d sessions (split %.3f)", version,
                     len(sessions), float(pop.report["split"]))
        return version

    def _build(self, sessions: list[str]) -> tuple[list[str], uupl.Population]:
        """Each session's cold model (the stored one where there is one, else computed
        and stored) and their population, fitted to the models as stored."""
        scope = self.settings.scope
        known = self.store.population_models(scope, sessions)
        self.store.add_population_models(
            scope, {s: self.cold_model(s) for s in sessions if s not in known})
        stored = self.store.population_models(scope, sessions)
        models = [stored[s] for s in sessions]
        return models, fit(models)

    def cold_model(self, session_id: str) -> str:
        """The session's final model of the scope's trial without a prior (its JSON):
        the stored one when it started cold, else refitted from its stored answers."""
        from uupl.elicit.session import ElicitationSession

        return ElicitationSession(self.store, session_id).cold_model_json(
            self.settings.condition)


__all__ = ["MAX_TIMEOUT", "POPULATION_KEYS", "PopulationBuilder", "PopulationSettings",
           "fit", "population_of", "report_json"]

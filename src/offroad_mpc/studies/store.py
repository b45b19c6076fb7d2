"""Results store of a study: one SQLite row per run, written as soon as the run finishes.

Rows are keyed by a hash of the run's full configuration (scenario, scheme, settings, tool
version), so a re-run computes only what is missing and never duplicates a row; a run that raised
is stored with its error. SQLite in WAL mode with a commit per row: a killed sweep loses at most
the runs in flight.

The store checks itself:

* on open, that the file is an SQLite database of this schema (``meta`` table with the schema
  version) and passes SQLite's integrity check; a directory, a file of another kind or schema, a
  truncated or damaged file is refused with one line (:class:`InputError`);
* one store holds one study: the sweep records the study's fingerprint (a hash of the scenario it
  varies: robot, simulation, planning and scheme settings) and refuses another study's;
* one sweep writes to a store at a time (an exclusive lock, released when the sweep ends or dies);
* every summary is strict JSON (no ``NaN``), checked when read back.

Runs whose worker process died are stored with ``error_kind = "worker_lost"``: the next sweep of
the study runs them again (and replaces the row); other errors are the run's result.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import sqlite3
import time
from pathlib import Path
from typing import Any, Iterable

from offroad_mpc import __version__
from offroad_mpc.core.errors import InputError
from offroad_mpc.core.io import parse_strict_json, strict_json

SCHEMA_VERSION = "2"
"""Version of the table layout below (1: the runs table alone, before the study fingerprint)."""

SCHEMA = (
    "CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    """CREATE TABLE IF NOT EXISTS runs (
        hash TEXT PRIMARY KEY,
        scheme TEXT NOT NULL,
        downhill_deg REAL,
        uphill_deg REAL,
        horizon_s REAL,
        config TEXT NOT NULL,
        summary TEXT,
        error TEXT,
        error_kind TEXT,
        elapsed_s REAL,
        finished_utc TEXT
    )""",
)
RUN_COLUMNS = ("hash", "scheme", "downhill_deg", "uphill_deg", "horizon_s", "config", "summary", "error", "error_kind",
               "elapsed_s", "finished_utc")
WORKER_LOST = "worker_lost"
"""``error_kind`` of a run whose worker died: run again by the next sweep."""

_SQLITE_HEADER = b"SQLite format 3\x00"


def config_hash(config: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of a run's configuration and the tool version."""
    canonical = json.dumps({"config": config, "version": __version__}, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()


def _damaged(path: Path, detail: str) -> InputError:
    return InputError(f"--store {path}: the results store is damaged ({detail}); move it away and run the sweep "
                      "again (finished runs are lost) or restore a copy")


class ResultStore:
    """An SQLite file of finished runs, checked on open.

    Parameters
    ----------
    path
        The store file.
    create
        Make a new store if there is none (a sweep); ``False`` (fit, report): it must exist.
    lock
        Hold the store for writing (a sweep): a second writer is refused while this one lives.
    """

    def __init__(self, path: str | Path, create: bool = True, lock: bool = False) -> None:
        self.path = Path(path)
        self._connection: sqlite3.Connection | None = None
        self._lock_handle = None
        if self.path.is_dir():
            raise InputError(f"--store {self.path}: is a directory; give the store's file (e.g. results/sweep.sqlite)")
        exists = self.path.exists() and self.path.stat().st_size > 0
        if not exists and not create:
            raise InputError(f"--store {self.path}: no such results store; run offroad-mpc sweep first")
        if exists:
            try:
                with open(self.path, "rb") as stream:
                    header = stream.read(len(_SQLITE_HEADER))
            except OSError as error:
                raise InputError(f"--store {self.path}: cannot read ({error.strerror or error})") from None
            if header != _SQLITE_HEADER:
                raise InputError(f"--store {self.path}: not a results store (not an SQLite database)")
        else:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as error:
                raise InputError(f"--store {self.path}: cannot create ({error.strerror or error})") from None
        if lock:
            self._lock()
        try:
            self._open(exists)
        except BaseException:
            self.close()
            raise

    def _lock(self) -> None:
        """An exclusive lock on the store for this process (kernel-released when it dies)."""
        try:
            handle = open(self.path, "a+b")
        except OSError as error:
            raise InputError(f"--store {self.path}: cannot write ({error.strerror or error})") from None
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            raise InputError(f"--store {self.path}: another sweep is writing to this store; wait for it to end or "
                             "use another --store") from None
        self._lock_handle = handle

    def _open(self, exists: bool) -> None:
        try:
            connection = sqlite3.connect(self.path, timeout=30)
            self._connection = connection
            if exists:
                self._check(connection)
            connection.execute("PRAGMA journal_mode=WAL")
            connection.execute("PRAGMA synchronous=FULL")
            for statement in SCHEMA:
                connection.execute(statement)
            connection.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (SCHEMA_VERSION,))
            connection.commit()
        except sqlite3.OperationalError as error:
            if "malformed" in str(error) or "not a database" in str(error):
                raise _damaged(self.path, str(error)) from None
            raise InputError(f"--store {self.path}: cannot open ({error})") from None
        except sqlite3.DatabaseError as error:
            raise _damaged(self.path, str(error)) from None

    def _check(self, connection: sqlite3.Connection) -> None:
        """Integrity and schema of an existing store."""
        problems = [row[0] for row in connection.execute("PRAGMA integrity_check(3)")]
        if problems != ["ok"]:
            raise _damaged(self.path, f"integrity check: {problems[0]}")
        tables = {row[0] for row in connection.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not tables:
            return
        if "meta" not in tables:
            known = ", ".join(sorted(tables))
            if tables == {"runs"}:
                raise InputError(f"--store {self.path}: written by an earlier offroad-mpc (store schema 1, no study "
                                 "record); sweep into a new store")
            raise InputError(f"--store {self.path}: not a results store of offroad-mpc (tables: {known})")
        version = connection.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        columns = tuple(row[1] for row in connection.execute("PRAGMA table_info(runs)"))
        if version is None or version[0] != SCHEMA_VERSION or columns != RUN_COLUMNS:
            found = "none" if version is None else version[0]
            raise InputError(f"--store {self.path}: store schema {found} is not this version's ({SCHEMA_VERSION}); "
                             "sweep into a new store")

    @property
    def connection(self) -> sqlite3.Connection:
        if self._connection is None:
            raise RuntimeError("the store is closed")
        return self._connection

    def close(self) -> None:
        if self._connection is not None:
            self._connection.close()
            self._connection = None
        if self._lock_handle is not None:
            self._lock_handle.close()
            self._lock_handle = None

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ the study
    def study(self) -> dict[str, Any] | None:
        """The study this store holds (fingerprint and description), or ``None`` if it holds none yet."""
        row = self.connection.execute("SELECT value FROM meta WHERE key = 'study'").fetchone()
        return None if row is None else parse_strict_json(row[0])

    def claim_study(self, fingerprint: str, description: dict[str, Any]) -> None:
        """Record the study of an empty store, or check that the store holds this one.

        Raises
        ------
        InputError
            The store holds another study (with the settings that differ, in a few words).
        """
        held = self.study()
        if held is None:
            self.connection.execute("INSERT INTO meta VALUES ('study', ?)",
                                    (strict_json({"fingerprint": fingerprint, **description}, indent=None),))
            self.connection.commit()
            return
        if held.get("fingerprint") != fingerprint:
            theirs, ours = held.get("scenario", {}), description.get("scenario", {})
            changed = sorted(key for key in set(theirs) | set(ours) if theirs.get(key) != ours.get(key))
            detail = f" ({', '.join(changed)} differ)" if changed else ""
            raise InputError(f"--store {self.path}: holds another study (fingerprint {held.get('fingerprint', '?')[:12]}, "
                             f"this one {fingerprint[:12]}{detail}); give a new --store for this study")

    # ------------------------------------------------------------------ rows
    def done(self) -> set[str]:
        """Hashes of the runs that need no new attempt (finished, or failed by their own error)."""
        return {row[0] for row in self.connection.execute(
            "SELECT hash FROM runs WHERE error_kind IS NULL OR error_kind != ?", (WORKER_LOST,))}

    def add(self, key: str, case: dict[str, Any], summary: dict[str, Any] | None, error: str | None, elapsed_s: float,
            error_kind: str | None = None) -> None:
        """Insert one finished run and commit; a stored row is never duplicated, and replaced only
        if its worker was lost."""
        if error is not None and error_kind is None:
            error_kind = "exception"
        self.connection.execute(
            f"INSERT INTO runs ({', '.join(RUN_COLUMNS)}) VALUES ({', '.join('?' * len(RUN_COLUMNS))}) "
            "ON CONFLICT(hash) DO UPDATE SET summary = excluded.summary, error = excluded.error, "
            "error_kind = excluded.error_kind, elapsed_s = excluded.elapsed_s, finished_utc = excluded.finished_utc "
            f"WHERE runs.error_kind = '{WORKER_LOST}'",
            (key, case["scheme"], case.get("downhill_deg"), case.get("uphill_deg"), case.get("horizon_s"),
             strict_json(case, indent=None), None if summary is None else strict_json(summary, indent=None),
             error, error_kind, elapsed_s, time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())),
        )
        self.connection.commit()

    def count(self) -> int:
        return int(self.connection.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def rows(self) -> list[dict[str, Any]]:
        """Every stored run, in a stable order (scheme, horizon, downhill, uphill).

        Raises
        ------
        InputError
            A row whose configuration or summary is not strict JSON (a damaged store).
        """
        try:
            cursor = self.connection.execute(
                "SELECT hash, scheme, downhill_deg, uphill_deg, horizon_s, config, summary, error, error_kind, elapsed_s "
                "FROM runs ORDER BY scheme, COALESCE(horizon_s, -1), downhill_deg, uphill_deg, hash"
            )
            fetched = cursor.fetchall()
        except sqlite3.DatabaseError as error:
            raise _damaged(self.path, str(error)) from None
        out = []
        for key, scheme, down, up, horizon, config, summary, error, kind, elapsed in fetched:
            try:
                parsed_config = parse_strict_json(config)
                parsed_summary = None if summary is None else parse_strict_json(summary)
            except (ValueError, TypeError) as problem:
                raise _damaged(self.path, f"run {str(key)[:12]}: {problem}") from None
            if parsed_summary is not None and not isinstance(parsed_summary, dict):
                raise _damaged(self.path, f"run {str(key)[:12]}: summary is not a record")
            out.append({"hash": key, "scheme": scheme, "downhill_deg": down, "uphill_deg": up, "horizon_s": horizon,
                        "config": parsed_config, "summary": parsed_summary, "error": error, "error_kind": kind,
                        "elapsed_s": elapsed})
        return out


def table(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Flat records (case parameters + every summary metric) for export and fitting."""
    flat = []
    for row in rows:
        record = {k: row[k] for k in ("hash", "scheme", "downhill_deg", "uphill_deg", "horizon_s", "error")}
        for key, value in (row["summary"] or {}).items():
            if isinstance(value, (int, float, bool, str)) or value is None:
                record[key] = value
        flat.append(record)
    return flat


__all__ = ["ResultStore", "SCHEMA_VERSION", "WORKER_LOST", "config_hash", "table"]

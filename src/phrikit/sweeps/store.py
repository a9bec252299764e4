"""The sweep store: one SQLite file (WAL) per sweep, one row per (run index, controller).

Tables::

    meta(key TEXT PRIMARY KEY, value TEXT)      hash, the sweep file's text, the base experiment, columns
    runs(run INTEGER, controller TEXT, sweep_hash TEXT, seed INTEGER, status TEXT, message TEXT,
         "<factor path>" REAL ..., "<metric>_<joint>" REAL ...,  PRIMARY KEY (run, controller))

Rows are written by the client process only, one transaction per chunk, so
a crash (``kill -9``) loses at most the chunks in flight and never leaves
half of one. Reopening the store with the same sweep resumes: finished
(run, controller) pairs are skipped. A store open for writing holds an
exclusive ``flock`` on ``sweep.sqlite.lock`` beside it until it is closed
(the OS releases it when the process ends, even on ``kill -9``); readers
(report, export, rerun) take no lock. A store made by another sweep (its
hash differs), a store another process holds locked, or a file that is not
a store is refused with one line (:class:`StoreError`) and left untouched.
"""

from __future__ import annotations

import fcntl
import json
import os
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from phrikit.errors import PhrikitError

__all__ = ["METRICS", "Store", "StoreError", "metric_columns"]

#: The per-joint metrics of :class:`phrikit.BatchResult` (docs/model.md section 6), in column order.
METRICS = ("E2a_e", "Ema", "E2a_U", "max_e", "max_U")
STORE_NAME = "sweep.sqlite"
SCHEMA_VERSION = "1"


class StoreError(PhrikitError):
    """A sweep store that cannot be used: another sweep's, locked, or not a store. One line."""


def metric_columns(n_joints: int) -> list[str]:
    """``E2a_e_1, E2a_e_2, Ema_1, ...``: one column per metric and joint (joints from 1)."""
    return [f"{m}_{j + 1}" for m in METRICS for j in range(n_joints)]


def _q(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


class Store:
    """An open sweep store (use as a context manager, or call :meth:`close`).

    Parameters
    ----------
    path : path
        The SQLite file.
    """

    def __init__(self, path: str | Path, *, readonly: bool = False):
        self.path = Path(path)
        self.db: sqlite3.Connection | None = None
        if readonly and not self.path.is_file():
            raise StoreError(f"{self.path}: no such sweep store")
        # A writer holds the flock of lock_path until close: two sweeps writing one store would compute the same
        # chunks and collide on their rows. The OS drops the lock when the process ends, kill -9 included.
        self._lock = None if readonly else self._take_lock()
        try:
            self._open(readonly)
        except BaseException:
            self.close()
            raise

    def _open(self, readonly: bool) -> None:
        try:
            if readonly:
                self.db = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, timeout=1.0)
            else:
                self.db = sqlite3.connect(self.path, timeout=1.0, isolation_level=None)
            self.db.execute("SELECT count(*) FROM sqlite_master").fetchone()
        except sqlite3.DatabaseError as exc:
            raise self._error(exc) from None
        self.meta: dict[str, str] = {}
        if self._has_table("meta"):
            self.meta = dict(self.db.execute("SELECT key, value FROM meta").fetchall())
            if "hash" not in self.meta:
                raise StoreError(f"{self.path}: not a phrikit sweep store (its meta table has no sweep hash)")
        elif self._has_table("runs") or readonly:
            raise StoreError(f"{self.path}: not a phrikit sweep store")

    @property
    def lock_path(self) -> Path:
        """The lock file beside the store (``sweep.sqlite.lock``); left in place, empty."""
        return self.path.with_name(self.path.name + ".lock")

    def _take_lock(self) -> int:
        try:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise StoreError(f"{self.lock_path}: cannot create the sweep store's lock file "
                             f"({exc.strerror or exc})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise self._locked() from None
        except OSError as exc:
            os.close(fd)
            raise StoreError(f"{self.lock_path}: cannot lock the sweep store ({exc.strerror or exc})") from None
        return fd

    def _locked(self) -> StoreError:
        return StoreError(f"{self.path}: the sweep store is locked by another process (is another sweep "
                          "writing to it?); try again when it has finished")

    def _error(self, exc: Exception) -> StoreError:
        text = str(exc)
        if "locked" in text or "busy" in text:
            return self._locked()
        return StoreError(f"{self.path}: not a usable sweep store ({text}); it was left untouched")

    def _has_table(self, name: str) -> bool:
        try:
            row = self.db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", (name,)).fetchone()
        except sqlite3.DatabaseError as exc:
            raise self._error(exc) from None
        return row is not None

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the database and release the writer's lock (closing twice is harmless)."""
        if self.db is not None:
            self.db.close()
            self.db = None
        if self._lock is not None:
            os.close(self._lock)  # releases the flock
            self._lock = None

    # --- creating / checking -----------------------------------------------------

    @property
    def initialised(self) -> bool:
        return bool(self.meta)

    def claim(self, sweep_hash: str, meta: dict[str, Any], factor_columns: list[str], metric_cols: list[str]):
        """Make this store the store of ``sweep_hash`` (a new file), or check that it already is.

        Raises
        ------
        StoreError
            The store belongs to another sweep, or is locked by another process.
        """
        if self.meta:
            if self.meta["hash"] != sweep_hash:
                raise StoreError(
                    f"{self.path}: this store was made by another sweep (hash {self.meta['hash'][:12]}, sweep "
                    f"{self.meta.get('name', '?')!r}; this file has hash {sweep_hash[:12]}); use another --out "
                    "folder, or delete the store to start over. It was left untouched"
                )
            self._check_writable()
            return
        try:
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("BEGIN IMMEDIATE")
            self.db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
            cols = ", ".join(f"{_q(c)} REAL" for c in [*factor_columns, *metric_cols])
            self.db.execute(
                "CREATE TABLE runs (run INTEGER NOT NULL, controller TEXT NOT NULL, sweep_hash TEXT NOT NULL, "
                f"seed INTEGER NOT NULL, status TEXT NOT NULL, message TEXT, {cols}, PRIMARY KEY (run, controller))"
            )
            full = {**meta, "hash": sweep_hash, "schema": SCHEMA_VERSION,
                    "factor_columns": json.dumps(factor_columns), "metric_columns": json.dumps(metric_cols)}
            self.db.executemany("INSERT INTO meta VALUES (?, ?)", [(k, str(v)) for k, v in full.items()])
            self.db.execute("COMMIT")
        except sqlite3.DatabaseError as exc:
            if self.db.in_transaction:
                self.db.execute("ROLLBACK")
            raise self._error(exc) from None
        self.meta = {k: str(v) for k, v in full.items()}

    def _check_writable(self) -> None:
        try:
            self.db.execute("BEGIN IMMEDIATE")
            self.db.execute("ROLLBACK")
        except sqlite3.DatabaseError as exc:
            raise self._error(exc) from None

    # --- rows --------------------------------------------------------------------

    @property
    def factor_columns(self) -> list[str]:
        return json.loads(self.meta["factor_columns"])

    @property
    def metric_columns(self) -> list[str]:
        return json.loads(self.meta["metric_columns"])

    def done(self) -> set[tuple[int, str]]:
        """The finished ``(run, controller)`` pairs."""
        return {(int(r), c) for r, c in self.db.execute("SELECT run, controller FROM runs")}

    def write_chunk(self, rows: list[tuple]) -> None:
        """Insert one chunk's rows in one transaction (all or none).

        Each row: ``(run, controller, seed, status, message, *factor values, *metrics)``.
        """
        cols = ["run", "controller", "sweep_hash", "seed", "status", "message", *self.factor_columns,
                *self.metric_columns]
        marks = ", ".join("?" * len(cols))
        h = self.meta["hash"]
        data = [(r[0], r[1], h, *r[2:]) for r in rows]
        try:
            self.db.execute("BEGIN IMMEDIATE")
            self.db.executemany(f"INSERT INTO runs ({', '.join(map(_q, cols))}) VALUES ({marks})", data)
            self.db.execute("COMMIT")
        except sqlite3.DatabaseError as exc:
            if self.db.in_transaction:
                self.db.execute("ROLLBACK")
            raise self._error(exc) from None

    def count(self) -> int:
        return int(self.db.execute("SELECT count(*) FROM runs").fetchone()[0])

    def columns(self) -> list[str]:
        return [r[1] for r in self.db.execute("PRAGMA table_info(runs)")]

    def rows(self, where: str = "", params: tuple = ()) -> Iterator[tuple]:
        """Every row (all columns, in :meth:`columns` order), by controller then run."""
        yield from self.db.execute(f"SELECT * FROM runs {where} ORDER BY controller, run", params)

    def table(self) -> dict[str, np.ndarray]:
        """Every column as an array (floats for factors and metrics, objects for the text columns)."""
        cols = self.columns()
        data = list(self.rows())
        out: dict[str, np.ndarray] = {}
        for i, c in enumerate(cols):
            vals = [r[i] for r in data]
            if c in ("controller", "sweep_hash", "status", "message"):
                out[c] = np.array(vals, dtype=object)
            elif c in ("run", "seed"):
                out[c] = np.array(vals, dtype=np.int64)
            else:
                out[c] = np.array([np.nan if x is None else x for x in vals], dtype=float)
        return out

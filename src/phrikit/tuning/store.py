"""The tuning store: one SQLite file per output folder, the optimiser's state and history after every step.

Table ``steps`` holds, per (method, controller, step), the point evaluated
(unit coordinates ``u``, JSON), its objective, the gradient's norm, the
failed scenarios and the optimiser's state after the step (a pickle: Adam's
moments, the CMA-ES object). A step is one transaction, so ``kill -9`` loses
at most the step in flight and a rerun continues from the last committed one.
Optuna keeps its own trials in its RDB storage (``optuna.sqlite`` beside it).
The store remembers the tuning file's hash and refuses another file's.
"""

from __future__ import annotations

import json
import pickle
import sqlite3
from pathlib import Path
from typing import Any, NamedTuple

from phrikit.errors import ParameterError

__all__ = ["STORE_NAME", "Step", "TuneStore"]

STORE_NAME = "tune.sqlite"


class Step(NamedTuple):
    step: int
    u: list[float]
    cost: float
    grad_norm: float | None
    failed: int
    state: Any
    wall: float


class TuneStore:
    """The store in folder ``out`` for tuning file hash ``digest``."""

    def __init__(self, out: Path, digest: str):
        self.path = Path(out) / STORE_NAME
        self.db = sqlite3.connect(self.path, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
        self.db.execute("CREATE TABLE IF NOT EXISTS steps (method TEXT, controller TEXT, step INTEGER, u TEXT, "
                        "cost REAL, grad_norm REAL, failed INTEGER, state BLOB, wall REAL, "
                        "PRIMARY KEY (method, controller, step))")
        row = self.db.execute("SELECT value FROM meta WHERE key = 'hash'").fetchone()
        if row is None:
            self.db.execute("INSERT INTO meta VALUES ('hash', ?)", (digest,))
        elif row[0] != digest:
            self.db.close()
            raise ParameterError("--out", str(out), f"a folder without another tuning's store ({self.path} holds "
                                 "a different tuning file's steps: choose another --out or delete it)")

    def add(self, method: str, controller: str, step: Step) -> None:
        with self.db:
            self.db.execute("INSERT INTO steps VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", (
                method, controller, step.step, json.dumps(step.u), step.cost, step.grad_norm, step.failed,
                None if step.state is None else pickle.dumps(step.state), step.wall))

    def steps(self, method: str, controller: str) -> list[Step]:
        rows = self.db.execute("SELECT step, u, cost, grad_norm, failed, state, wall FROM steps WHERE method = ? "
                               "AND controller = ? ORDER BY step", (method, controller)).fetchall()
        return [Step(s, json.loads(u), c, g, f, None if st is None else pickle.loads(st), w)
                for s, u, c, g, f, st, w in rows]

    def remember(self, key: str, value: str) -> str:
        """The value stored under ``key``, ``value`` stored first if there is none."""
        with self.db:
            self.db.execute("INSERT OR IGNORE INTO meta VALUES (?, ?)", (key, value))
        return self.db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()[0]

    def close(self) -> None:
        self.db.close()

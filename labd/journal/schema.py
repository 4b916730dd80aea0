"""The journal's SQLite file: connection settings, tables, and schema versions.

WAL with `synchronous=FULL` makes every COMMIT durable (the WAL is fsync'd before COMMIT
returns), so what the journal acknowledged survives kill -9 and power loss, and readers in other
processes see a consistent snapshot while the daemon writes. The schema version is
`PRAGMA user_version`; each entry of `MIGRATIONS` takes the file one version up.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from labd.durability import fsync_directory
from labd.journal.records import JournalError

DB_NAME = "labd.db"

_V1 = """
CREATE TABLE campaigns (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL,
    policy      TEXT NOT NULL,
    state       TEXT NOT NULL
                CHECK (state IN ('queued', 'running', 'paused', 'stopped', 'done')),
    reason      TEXT,
    created_at  REAL NOT NULL,
    updated_at  REAL NOT NULL
);
CREATE TABLE recipes (
    id          INTEGER PRIMARY KEY,
    sha256      TEXT NOT NULL UNIQUE,
    name        TEXT NOT NULL,
    duration_s  REAL NOT NULL,
    n_samples   INTEGER NOT NULL,
    body        TEXT NOT NULL
);
CREATE TABLE items (
    id           INTEGER PRIMARY KEY,
    campaign_id  INTEGER NOT NULL REFERENCES campaigns (id),
    trial_index  INTEGER NOT NULL,
    recipe_id    INTEGER NOT NULL REFERENCES recipes (id),
    position     INTEGER NOT NULL,
    state        TEXT NOT NULL
                 CHECK (state IN ('queued', 'running', 'done', 'failed', 'aborted',
                                  'interrupted', 'removed')),
    attempts     INTEGER NOT NULL DEFAULT 0,
    last_error   TEXT,
    created_at   REAL NOT NULL,
    updated_at   REAL NOT NULL,
    started_at   REAL,
    finished_at  REAL
);
CREATE INDEX items_by_state ON items (state, position);
CREATE INDEX items_by_campaign ON items (campaign_id, state);
CREATE TABLE results (
    id                    INTEGER PRIMARY KEY,
    item_id               INTEGER NOT NULL REFERENCES items (id),
    attempt               INTEGER NOT NULL,
    status                TEXT NOT NULL
                          CHECK (status IN ('done', 'failed', 'aborted', 'interrupted')),
    peak_eta_measured_m   REAL,
    peak_eta_predicted_m  REAL,
    metrics               TEXT NOT NULL,
    file_path             TEXT,
    frame_drops           INTEGER,
    stream_jitter_p99_s   REAL,
    started_at            REAL,
    finished_at           REAL,
    recorded_at           REAL NOT NULL,
    row                   TEXT NOT NULL
);
CREATE INDEX results_by_item ON results (item_id, attempt);
CREATE TABLE history (
    id           INTEGER PRIMARY KEY,
    at           REAL NOT NULL,
    event        TEXT NOT NULL,
    campaign_id  INTEGER,
    item_id      INTEGER,
    message      TEXT NOT NULL,
    data         TEXT NOT NULL
);
CREATE INDEX history_by_campaign ON history (campaign_id, id);
CREATE INDEX history_by_item ON history (item_id, id);
"""

_V2 = """
CREATE TABLE learn_iterations (
    id                   INTEGER PRIMARY KEY,
    campaign_id          INTEGER NOT NULL REFERENCES campaigns (id),
    iteration            INTEGER NOT NULL,
    result_id            INTEGER NOT NULL UNIQUE REFERENCES results (id),
    recipe_id            INTEGER NOT NULL REFERENCES recipes (id),
    planned_limit_m      REAL NOT NULL,
    duration_s           REAL NOT NULL,
    predicted_peak_m     REAL,
    measured_peak_m      REAL NOT NULL,
    measured_residual_m  REAL NOT NULL,
    measured_cost        REAL NOT NULL,
    in_band              INTEGER NOT NULL,
    action               TEXT NOT NULL,
    next_recipe_id       INTEGER REFERENCES recipes (id),
    next_limit_m         REAL,
    recorded_at          REAL NOT NULL,
    UNIQUE (campaign_id, iteration)
);
"""
"""Learning across trials (`policy.learn`): one row per observed trial, its plan and result and
what the loop did next; unique per campaign and iteration, so a restart cannot count one twice."""

MIGRATIONS: tuple[str, ...] = (_V1, _V2)
SCHEMA_VERSION = len(MIGRATIONS)

TABLES = ("campaigns", "recipes", "items", "results", "history", "learn_iterations")


def connect(path: Path, *, read_only: bool = False) -> sqlite3.Connection:
    """Open the journal file, creating and migrating it unless `read_only`.

    Transactions are explicit (`isolation_level=None`); the connection may move between threads
    (the async wrapper runs it on one worker thread), and `Journal` serialises access with a lock.
    """
    if read_only:
        uri = f"{path.resolve().as_uri()}?mode=ro"
        conn = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False)
        try:
            _check_version(conn, path)
        except BaseException:
            conn.close()
            raise
        return conn

    created = not path.exists()
    path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(path, isolation_level=None, check_same_thread=False, timeout=10.0)
    try:
        mode = conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode != "wal":
            raise JournalError(f"{path}: cannot switch to WAL (journal_mode is {mode!r})")
        conn.execute("PRAGMA synchronous=FULL")
        conn.execute("PRAGMA foreign_keys=ON")
        _migrate(conn, path)
    except BaseException:
        conn.close()
        raise
    if created:
        fsync_directory(path.parent)
    return conn


def _check_version(conn: sqlite3.Connection, path: Path) -> int:
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    if version > SCHEMA_VERSION:
        raise JournalError(f"{path}: schema version {version} is newer than this labd's "
                           f"({SCHEMA_VERSION}); upgrade labd")
    return version


def _migrate(conn: sqlite3.Connection, path: Path) -> None:
    conn.execute("BEGIN IMMEDIATE")
    try:
        version = _check_version(conn, path)
        for number, script in enumerate(MIGRATIONS[version:], start=version + 1):
            # executescript() would COMMIT first; run statement by statement inside our BEGIN.
            for statement in filter(str.strip, script.split(";")):
                conn.execute(statement)
            conn.execute(f"PRAGMA user_version = {number}")
        conn.execute("COMMIT")
    except BaseException:
        if conn.in_transaction:
            conn.execute("ROLLBACK")
        raise

"""The object library: categories, labelled scans and trained models in one SQLite file.

Tables: ``meta`` (schema, version), ``categories`` (name), ``scans`` (category, occupancy and
counts as zlib-compressed little-endian blobs -- uint8 and int32, grid_size^3 -- plus object
spec, source path, metadata JSON and a content hash), ``models`` (network kind, checkpoint
bytes, class names JSON, metrics JSON, the library version it was trained on).

- Every change is one transaction (``BEGIN IMMEDIATE`` ... ``COMMIT``) in WAL mode (while a
  writer has it open; rollback-journal mode at rest) with ``synchronous=FULL``: a crash or an exception mid-write leaves the library exactly as it was
  before that change.
- Every change of the categories or scans increments the ``version`` row. A model records the
  version of the snapshot it was trained on, and ``save_model`` refuses (``StaleModelError``)
  a model trained on an older version than the library's: two learners on one library never
  replace a newer model with one that misses a category (``learning.learn`` retrains).
- kiip's files carry ``PRAGMA application_id`` = 0x4B494950 ("KIIP"). Any other SQLite file
  (or a file that is not SQLite) is refused before anything is written to it.
- Adding a scan that is already in its category is a no-op (content hash); adding one that the
  library holds under another category is refused.

``default_library_path()``: $KIIP_LIBRARY, else ``~/.kiip/library.sqlite``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import time
import urllib.parse
import zlib
from pathlib import Path

import numpy as np

from kiip_drake.learning.checkpoint import checkpoint_bytes, load_checkpoint
from kiip_drake.learning.model import UNKNOWN, TrainedModel

APPLICATION_ID = 0x4B494950     # "KIIP", in the SQLite header
SCHEMA_VERSION = 2              # 2: version row, models.library_version, application_id
_TABLES = {"meta", "categories", "scans", "models"}
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS categories (
    id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE, created_s REAL NOT NULL);
CREATE TABLE IF NOT EXISTS scans (
    id INTEGER PRIMARY KEY,
    category_id INTEGER NOT NULL REFERENCES categories(id) ON DELETE CASCADE,
    grid_size INTEGER NOT NULL, occupancy BLOB NOT NULL, counts BLOB NOT NULL,
    object TEXT NOT NULL DEFAULT '', source TEXT NOT NULL DEFAULT '',
    metadata TEXT NOT NULL DEFAULT '{}', sha256 TEXT NOT NULL, created_s REAL NOT NULL,
    UNIQUE (category_id, sha256));
CREATE TABLE IF NOT EXISTS models (
    id INTEGER PRIMARY KEY, kind TEXT NOT NULL, checkpoint BLOB NOT NULL,
    class_names TEXT NOT NULL, metrics TEXT NOT NULL, num_scans INTEGER NOT NULL,
    created_s REAL NOT NULL, library_version INTEGER NOT NULL DEFAULT 0)
"""
_META_KEYS = ("voxel_size", "grid_origin_G", "X_GO", "complete", "protocol_digest", "faults",
              "grasp_seed")


class LibraryError(RuntimeError):
    """A library file that cannot be opened, is not a kiip library, or a bad request."""


class StaleModelError(LibraryError):
    """A model trained on an older version of the library than the one it would be saved in."""


def default_library_path() -> Path:
    return Path(os.environ.get("KIIP_LIBRARY") or Path.home() / ".kiip" / "library.sqlite")


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _encode(a: np.ndarray, dtype) -> bytes:
    return zlib.compress(np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<"))
                         .tobytes(), 6)


def _decode(blob: bytes, dtype, n: int) -> np.ndarray:
    a = np.frombuffer(zlib.decompress(blob), dtype=np.dtype(dtype).newbyteorder("<"))
    return a.reshape((n,) * 3).astype(dtype)


def _identify(db: sqlite3.Connection, path: Path) -> str:
    """What the open file is: "kiip" (this schema), "legacy" (a kiip library of schema 1,
    before application_id), "empty" (no tables: a new file) or raises LibraryError."""
    try:
        app_id = db.execute("PRAGMA application_id").fetchone()[0]
        tables = {r[0] for r in db.execute(
            "SELECT name FROM sqlite_master WHERE type='table' AND name NOT LIKE 'sqlite_%'")}
    except sqlite3.DatabaseError as e:
        raise LibraryError(f"{path}: not a kiip object library: not a readable SQLite "
                           f"database ({e}); refusing to change it") from None
    if app_id == APPLICATION_ID:
        row = db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        if row is None or row[0] != str(SCHEMA_VERSION):
            raise LibraryError(f"{path}: library schema {row and row[0]}, this kiip reads "
                               f"schema {SCHEMA_VERSION}")
        return "kiip"
    if app_id == 0 and not tables:
        return "empty"
    if app_id == 0 and tables == _TABLES:
        row = db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        if row is not None and row[0] == "1":
            return "legacy"
    raise LibraryError(
        f"{path}: not a kiip object library (SQLite application_id {app_id:#x}, expected "
        f"{APPLICATION_ID:#x}; tables {sorted(tables)}); refusing to read or change it. "
        "Point --library or $KIIP_LIBRARY at a kiip library, or at a new file")


def _connect(path: Path, readonly: bool) -> sqlite3.Connection:
    if readonly:
        uri = "file:" + urllib.parse.quote(str(path.resolve())) + "?mode=ro"
        return sqlite3.connect(uri, uri=True, isolation_level=None, timeout=30.0)
    return sqlite3.connect(str(path), isolation_level=None, timeout=30.0)


class ObjectLibrary:
    """An open library file. Use as a context manager or ``close()``.

    ``readonly=False`` (learning): a missing file is created. ``readonly=True`` (classifying,
    listing): the file must exist and is never written. Either way a file that is not a kiip
    library raises LibraryError and is left exactly as it was."""

    def __init__(self, path=None, *, readonly: bool = False):
        self.path = Path(path) if path is not None else default_library_path()
        self.readonly = readonly
        if self.path.is_dir():
            raise LibraryError(f"{self.path}: is a folder, expected an object library file")
        exists = self.path.exists() and self.path.stat().st_size > 0
        if readonly and not exists:
            raise LibraryError(f"{self.path}: no object library here yet (`kiip learn --label "
                               "NAME SCAN...` creates one)")
        try:
            if exists:   # look before writing anything: a foreign file is refused untouched
                probe = _connect(self.path, readonly=True)
                try:
                    kind = _identify(probe, self.path)
                finally:
                    probe.close()
            else:
                kind = "empty"
                self.path.parent.mkdir(parents=True, exist_ok=True)
            if readonly and kind == "empty":
                raise LibraryError(f"{self.path}: an empty SQLite file, no object library yet "
                                   "(`kiip learn --label NAME SCAN...` creates one)")
            if readonly and kind == "legacy":
                readonly_connection = False   # one-time upgrade of kiip's own older file
            else:
                readonly_connection = readonly
            self._db = _connect(self.path, readonly=readonly_connection)
            try:
                if not readonly_connection:
                    self._db.execute("PRAGMA journal_mode=WAL")
                    self._db.execute("PRAGMA synchronous=FULL")
                self._db.execute("PRAGMA foreign_keys=ON")
                if kind != "kiip":
                    self._initialize()
            except BaseException:
                self._db.close()
                raise
        except sqlite3.DatabaseError as e:
            raise LibraryError(f"{self.path}: not a readable kiip object library ({e})") from e
        except OSError as e:
            raise LibraryError(f"{self.path}: cannot open the object library ({e})") from e

    def _initialize(self):
        """Creates the tables in a new file, or upgrades a schema-1 kiip library."""
        with self.transaction(_upgrade=True) as db:
            again = _identify(db, self.path)   # another process may have done it meanwhile
            if again == "kiip":
                return
            if again == "legacy":
                db.execute("ALTER TABLE models ADD COLUMN library_version INTEGER NOT NULL "
                           "DEFAULT 0")
            else:
                for stmt in filter(str.strip, _SCHEMA.split(";")):
                    db.execute(stmt)
            db.execute("INSERT OR REPLACE INTO meta VALUES ('schema', ?)",
                       (str(SCHEMA_VERSION),))
            db.execute("INSERT OR IGNORE INTO meta VALUES ('version', '0')")
            db.execute(f"PRAGMA application_id = {APPLICATION_ID}")

    # --- plumbing ---

    def close(self):
        """Closes the file. A writer that is the last one out leaves it in rollback-journal
        mode, so that read-only commands (classify, library), which cannot remove the WAL
        files they would open, leave no -wal / -shm files beside it; the next writer turns
        WAL on again. With other connections open the switch is refused at once, and skipped."""
        if not self.readonly:
            try:
                self._db.execute("PRAGMA busy_timeout = 0")
                self._db.execute("PRAGMA journal_mode = DELETE")
            except sqlite3.OperationalError:
                pass
        self._db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @contextlib.contextmanager
    def transaction(self, _upgrade=False):
        """All statements inside commit together or not at all (rollback on any exception).
        ``BEGIN IMMEDIATE`` takes the write lock at the start, so a read-modify-write inside
        sees no other writer."""
        if self.readonly and not _upgrade:
            raise LibraryError(f"{self.path}: opened read-only")
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    @contextlib.contextmanager
    def _snapshot(self):
        """Reads inside see one consistent state of the file (a WAL read transaction)."""
        self._db.execute("BEGIN")
        try:
            yield self._db
        finally:
            self._db.execute("COMMIT")

    def integrity_check(self) -> str:
        """SQLite's own check of the file: "ok" when whole."""
        return self._db.execute("PRAGMA integrity_check").fetchone()[0]

    def version(self) -> int:
        """The library's version: incremented by every change of its categories or scans."""
        return int(self._db.execute("SELECT value FROM meta WHERE key='version'").fetchone()[0])

    @staticmethod
    def _bump_version(db):
        db.execute("UPDATE meta SET value = CAST(CAST(value AS INTEGER) + 1 AS TEXT) "
                   "WHERE key='version'")

    # --- categories and scans ---

    def _category_id(self, name: str, create: bool) -> int | None:
        row = self._db.execute("SELECT id FROM categories WHERE name=?", (name,)).fetchone()
        if row is not None:
            return int(row[0])
        if not create:
            return None
        return int(self._db.execute("INSERT INTO categories (name, created_s) VALUES (?, ?)",
                                    (name, time.time())).lastrowid)

    @staticmethod
    def check_label(label: str) -> str:
        text = str(label)
        label = text.strip()
        if not label or label == UNKNOWN or label != text or "\n" in label:
            raise LibraryError(f"bad category name {text!r} (expected a non-empty name without "
                               f"surrounding spaces, not '{UNKNOWN}')")
        return label

    @staticmethod
    def scan_digest(d: dict) -> str:
        """The content hash the library keys a scan by (of its occupancy and counts)."""
        occ = np.asarray(d["occupancy"])
        counts = np.asarray(d.get("counts", occ), np.int32)
        return hashlib.sha256(_encode(occ, np.uint8) + _encode(counts, np.int32)).hexdigest()

    def add_scans(self, label: str, scans: list[dict], *, _after_each=None) -> int:
        """Adds ``scans`` (scan dicts) under category ``label`` (created if new) in one
        transaction; returns how many were new. A scan with no occupied voxel, or one the
        library holds under another category, raises LibraryError and nothing is added.
        (``_after_each(i)`` is a test hook.)"""
        label = self.check_label(label)
        added = 0
        with self.transaction() as db:
            created = self._category_id(label, create=False) is None
            cid = self._category_id(label, create=True)
            row = db.execute("SELECT grid_size FROM scans LIMIT 1").fetchone()
            grid_size = None if row is None else int(row[0])
            for i, d in enumerate(scans):
                name = d.get("path", f"#{i}")
                occ = np.asarray(d["occupancy"])
                counts = np.asarray(d.get("counts", occ), np.int32)
                n = occ.shape[0] if occ.ndim else 0
                if occ.shape != (n,) * 3 or counts.shape != occ.shape:
                    raise LibraryError(f"scan {name}: occupancy {occ.shape} and "
                                       f"counts {counts.shape} must be equal cubes")
                if grid_size is not None and n != grid_size:
                    raise LibraryError(f"scan {name}: a {n}^3 grid, but the library holds "
                                       f"{grid_size}^3 grids; nothing was added")
                grid_size = n
                if not occ.any():
                    raise LibraryError(f"scan {name}: no occupied voxel (an empty scan); "
                                       "nothing was added")
                occ_b, counts_b = _encode(occ, np.uint8), _encode(counts, np.int32)
                digest = hashlib.sha256(occ_b + counts_b).hexdigest()
                other = db.execute(
                    "SELECT c.name, s.id FROM scans s JOIN categories c ON c.id = s.category_id"
                    " WHERE s.sha256 = ? AND s.category_id != ?", (digest, cid)).fetchone()
                if other is not None:
                    raise LibraryError(
                        f"scan {name}: the library already holds this scan under "
                        f"'{other[0]}' (scan #{other[1]}), not '{label}'; nothing was added "
                        f"(`kiip forget --scan-id {other[1]}` first to relabel it)")
                meta = {k: _jsonable(d[k]) for k in _META_KEYS if k in d}
                cur = db.execute(
                    "INSERT OR IGNORE INTO scans (category_id, grid_size, occupancy, counts, "
                    "object, source, metadata, sha256, created_s) VALUES (?,?,?,?,?,?,?,?,?)",
                    (cid, n, occ_b, counts_b, str(d.get("object", "")), str(d.get("path", "")),
                     json.dumps(meta), digest, time.time()))
                added += cur.rowcount
                if _after_each is not None:
                    _after_each(i)
            if added or created:
                self._bump_version(db)
        return added

    def categories(self) -> list[tuple[str, int]]:
        """[(name, number of scans)], by name."""
        return [(r[0], int(r[1])) for r in self._db.execute(
            "SELECT c.name, COUNT(s.id) FROM categories c LEFT JOIN scans s ON s.category_id = "
            "c.id GROUP BY c.id ORDER BY c.name")]

    def remove_category(self, name: str) -> bool:
        """Removes a category and its scans; True if it was there."""
        with self.transaction() as db:
            gone = db.execute("DELETE FROM categories WHERE name=?", (name,)).rowcount > 0
            if gone:
                self._bump_version(db)
            return gone

    def remove_scans(self, ids) -> int:
        """Removes the scans with these ids (``scans()[i]["id"]``); a category left without
        scans is removed too. Returns how many scans were removed."""
        ids = [int(i) for i in ids]
        with self.transaction() as db:
            n = sum(db.execute("DELETE FROM scans WHERE id=?", (i,)).rowcount for i in ids)
            db.execute("DELETE FROM categories WHERE id NOT IN (SELECT category_id FROM scans)")
            if n:
                self._bump_version(db)
            return n

    def find_scans(self, digest: str) -> list[tuple[int, str]]:
        """[(scan id, category)] of the stored scans with this content hash."""
        return [(int(r[0]), r[1]) for r in self._db.execute(
            "SELECT s.id, c.name FROM scans s JOIN categories c ON c.id = s.category_id "
            "WHERE s.sha256 = ?", (digest,))]

    def scans(self, labels=None) -> list[dict]:
        """Scan dicts (id, occupancy, counts, label, object, path, grasp_index, metadata keys)
        of the given categories (default: all), in insertion order."""
        rows = self._db.execute(
            "SELECT c.name, s.grid_size, s.occupancy, s.counts, s.object, s.source, s.metadata, "
            "s.id FROM scans s JOIN categories c ON c.id = s.category_id ORDER BY s.id"
        ).fetchall()
        out, seen = [], {}
        for name, n, occ, counts, obj, src, meta, sid in rows:
            if labels is not None and name not in labels:
                continue
            d = dict(json.loads(meta))
            d.update(occupancy=_decode(occ, np.uint8, n), counts=_decode(counts, np.int32, n),
                     label=name, object=obj, path=src, grasp_index=seen.get(name, 0),
                     id=int(sid))
            seen[name] = seen.get(name, 0) + 1
            out.append(d)
        return out

    def snapshot(self) -> tuple[int, list[dict]]:
        """(version, every scan) read together: what a model trained now is trained on."""
        with self._snapshot():
            return self.version(), self.scans()

    # --- models ---

    def save_model(self, model: TrainedModel, *, library_version: int | None = None) -> int:
        """Stores ``model`` (its checkpoint bytes); returns its id. The newest is the active
        one. ``library_version`` is the version of the scans it was trained on (default: the
        current one); if the library has changed since, StaleModelError is raised and nothing
        is stored, so a model that misses newer scans never replaces a newer model."""
        data = checkpoint_bytes(model)
        with self.transaction() as db:
            current = self.version()
            trained_on = current if library_version is None else int(library_version)
            if trained_on != current:
                raise StaleModelError(
                    f"{self.path}: the model was trained on library version {trained_on}, but "
                    f"the library is now at version {current} (another learner changed it "
                    "meanwhile); not saved")
            return int(db.execute(
                "INSERT INTO models (kind, checkpoint, class_names, metrics, num_scans, "
                "created_s, library_version) VALUES (?,?,?,?,?,?,?)",
                (model.kind, data, json.dumps(model.class_names),
                 json.dumps(model.metrics), int(model.metrics.get("num_scans", 0)),
                 time.time(), trained_on)).lastrowid)

    def remove_models(self) -> int:
        with self.transaction() as db:
            return db.execute("DELETE FROM models").rowcount

    def models(self) -> list[dict]:
        """[{id, kind, class_names, metrics, num_scans, created_s, library_version}], oldest
        first."""
        return [dict(id=r[0], kind=r[1], class_names=json.loads(r[2]),
                     metrics=json.loads(r[3]), num_scans=r[4], created_s=r[5],
                     library_version=r[6])
                for r in self._db.execute("SELECT id, kind, class_names, metrics, num_scans, "
                                          "created_s, library_version FROM models ORDER BY id")]

    def latest_model_info(self) -> dict | None:
        models = self.models()
        return models[-1] if models else None

    def latest_model(self) -> TrainedModel | None:
        """The newest stored model (loaded weights-only), or None if there is none."""
        row = self._db.execute("SELECT id, checkpoint FROM models ORDER BY id DESC LIMIT 1"
                               ).fetchone()
        if row is None:
            return None
        return load_checkpoint(row[1], name=f"{self.path} (model #{row[0]})")

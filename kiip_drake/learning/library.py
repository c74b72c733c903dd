"""The object library: categories, labelled scans and trained models in one SQLite file.

Tables: ``categories`` (name), ``scans`` (category, occupancy and counts as zlib-compressed
little-endian blobs -- uint8 and int32, grid_size^3 -- plus object spec, source path, metadata
JSON and a content hash), ``models`` (network kind, checkpoint bytes, class names JSON, metrics
JSON). Every change is one transaction (``BEGIN IMMEDIATE`` ... ``COMMIT``) in WAL mode with
``synchronous=FULL``: a crash or an exception mid-write leaves the library exactly as it was
before that change. Adding a scan that is already in its category is a no-op (content hash).

``default_library_path()``: $KIIP_LIBRARY, else ``~/.kiip/library.sqlite``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import time
import zlib
from pathlib import Path

import numpy as np

from kiip_drake.learning.checkpoint import checkpoint_bytes, load_checkpoint
from kiip_drake.learning.model import UNKNOWN, TrainedModel

SCHEMA_VERSION = 1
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
    created_s REAL NOT NULL);
"""
_META_KEYS = ("voxel_size", "grid_origin_G", "X_GO", "complete", "protocol_digest", "faults",
              "grasp_seed")


class LibraryError(RuntimeError):
    """A library file that cannot be opened, is not a kiip library, or a bad request."""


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


class ObjectLibrary:
    """An open library file (created if missing). Use as a context manager or ``close()``."""

    def __init__(self, path=None):
        self.path = Path(path) if path is not None else default_library_path()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._db = sqlite3.connect(str(self.path), isolation_level=None, timeout=30.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            with self.transaction():
                for stmt in filter(str.strip, _SCHEMA.split(";")):
                    self._db.execute(stmt)
                row = self._db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
                if row is None:
                    self._db.execute("INSERT INTO meta VALUES ('schema', ?)",
                                     (str(SCHEMA_VERSION),))
                elif row[0] != str(SCHEMA_VERSION):
                    raise LibraryError(f"{self.path}: library schema {row[0]}, this code reads "
                                       f"schema {SCHEMA_VERSION}")
        except sqlite3.DatabaseError as e:
            raise LibraryError(f"{self.path}: not a readable kiip object library ({e})") from e

    # --- plumbing ---

    def close(self):
        self._db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @contextlib.contextmanager
    def transaction(self):
        """All statements inside commit together or not at all (rollback on any exception)."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def integrity_check(self) -> str:
        """SQLite's own check of the file: "ok" when whole."""
        return self._db.execute("PRAGMA integrity_check").fetchone()[0]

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
        label = str(label).strip()
        if not label or label == UNKNOWN or label != label.strip() or "\n" in label:
            raise LibraryError(f"bad category name {label!r} (non-empty, not '{UNKNOWN}')")
        return label

    def add_scans(self, label: str, scans: list[dict], *, _after_each=None) -> int:
        """Adds ``scans`` (scan dicts) under category ``label`` (created if new) in one
        transaction; returns how many were new. (``_after_each(i)`` is a test hook.)"""
        label = self.check_label(label)
        added = 0
        with self.transaction() as db:
            cid = self._category_id(label, create=True)
            for i, d in enumerate(scans):
                occ = np.asarray(d["occupancy"])
                counts = np.asarray(d.get("counts", occ), np.int32)
                n = occ.shape[0]
                if occ.shape != (n,) * 3 or counts.shape != occ.shape:
                    raise LibraryError(f"scan {d.get('path', i)}: occupancy {occ.shape} and "
                                       f"counts {counts.shape} must be equal cubes")
                occ_b, counts_b = _encode(occ, np.uint8), _encode(counts, np.int32)
                digest = hashlib.sha256(occ_b + counts_b).hexdigest()
                meta = {k: _jsonable(d[k]) for k in _META_KEYS if k in d}
                cur = db.execute(
                    "INSERT OR IGNORE INTO scans (category_id, grid_size, occupancy, counts, "
                    "object, source, metadata, sha256, created_s) VALUES (?,?,?,?,?,?,?,?,?)",
                    (cid, n, occ_b, counts_b, str(d.get("object", "")), str(d.get("path", "")),
                     json.dumps(meta), digest, time.time()))
                added += cur.rowcount
                if _after_each is not None:
                    _after_each(i)
        return added

    def categories(self) -> list[tuple[str, int]]:
        """[(name, number of scans)], by name."""
        return [(r[0], int(r[1])) for r in self._db.execute(
            "SELECT c.name, COUNT(s.id) FROM categories c LEFT JOIN scans s ON s.category_id = "
            "c.id GROUP BY c.id ORDER BY c.name")]

    def remove_category(self, name: str) -> bool:
        with self.transaction() as db:
            return db.execute("DELETE FROM categories WHERE name=?", (name,)).rowcount > 0

    def scans(self, labels=None) -> list[dict]:
        """Scan dicts (occupancy, counts, label, object, path, grasp_index, metadata keys) of
        the given categories (default: all), in insertion order."""
        rows = self._db.execute(
            "SELECT c.name, s.grid_size, s.occupancy, s.counts, s.object, s.source, s.metadata "
            "FROM scans s JOIN categories c ON c.id = s.category_id ORDER BY s.id").fetchall()
        out, seen = [], {}
        for name, n, occ, counts, obj, src, meta in rows:
            if labels is not None and name not in labels:
                continue
            d = dict(json.loads(meta))
            d.update(occupancy=_decode(occ, np.uint8, n), counts=_decode(counts, np.int32, n),
                     label=name, object=obj, path=src, grasp_index=seen.get(name, 0))
            seen[name] = seen.get(name, 0) + 1
            out.append(d)
        return out

    # --- models ---

    def save_model(self, model: TrainedModel) -> int:
        """Stores ``model`` (its checkpoint bytes); returns its id. The newest is the active
        one."""
        data = checkpoint_bytes(model)
        with self.transaction() as db:
            return int(db.execute(
                "INSERT INTO models (kind, checkpoint, class_names, metrics, num_scans, "
                "created_s) VALUES (?,?,?,?,?,?)",
                (model.kind, data, json.dumps(model.class_names),
                 json.dumps(model.metrics), int(model.metrics.get("num_scans", 0)),
                 time.time())).lastrowid)

    def models(self) -> list[dict]:
        """[{id, kind, class_names, metrics, num_scans, created_s}], oldest first."""
        return [dict(id=r[0], kind=r[1], class_names=json.loads(r[2]),
                     metrics=json.loads(r[3]), num_scans=r[4], created_s=r[5])
                for r in self._db.execute("SELECT id, kind, class_names, metrics, num_scans, "
                                          "created_s FROM models ORDER BY id")]

    def latest_model(self) -> TrainedModel | None:
        """The newest stored model (loaded weights-only), or None if there is none."""
        row = self._db.execute("SELECT id, checkpoint FROM models ORDER BY id DESC LIMIT 1"
                               ).fetchone()
        if row is None:
            return None
        return load_checkpoint(row[1], name=f"{self.path} (model #{row[0]})")

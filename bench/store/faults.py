"""What can go wrong with a run log, and the transaction that never half-writes.

Storage faults: SQLite saying the disk is full, an I/O error, a read-only database or a file
it cannot open (``sqlite3.OperationalError``), and an ``OSError`` from the file system, become
:class:`bench.errors.StorageFault` (exit code 4), one line naming the log file and the reason
(:func:`storage_fault`; a method of the log wrapped by :func:`guarded`). A transaction that
fails is rolled back (when SQLite has not already done so): what was committed before it
stays. Bad use of the log, or a file that is not one, is a :class:`RunLogError` (exit 2).
"""
from __future__ import annotations

import functools
import os
import resource
import sqlite3
from pathlib import Path

from bench.errors import InputError, StorageFault


class RunLogError(InputError):
    """Bad use of the run log (unknown run id, status, frame field) or a file that is not one."""


# SQLite's primary result codes that mean the storage failed (the extended codes are these
# followed by "_...": SQLITE_IOERR_WRITE, SQLITE_READONLY_DBMOVED, ...), and the texts SQLite
# gives for them (an error raised without a code, as by a test or a wrapper, has only its text)
_STORAGE_CODES = ("SQLITE_FULL", "SQLITE_IOERR", "SQLITE_READONLY", "SQLITE_CANTOPEN")
_STORAGE_TEXTS = ("database or disk is full", "disk i/o error", "readonly database",
                  "unable to open database file")


def is_storage_error(exc: BaseException) -> bool:
    """True for the errors that mean the log's storage failed: an ``OSError``, or an SQLite
    error saying full, I/O error, read-only or cannot open."""
    if isinstance(exc, StorageFault):
        return True
    if isinstance(exc, OSError):
        return True
    if not isinstance(exc, sqlite3.OperationalError):
        return False
    name = getattr(exc, "sqlite_errorname", None)
    if name:
        return any(name == c or name.startswith(c + "_") for c in _STORAGE_CODES)
    text = str(exc).lower()
    return any(t in text for t in _STORAGE_TEXTS)


def storage_fault(path, exc: BaseException, doing: str | None = None) -> StorageFault | None:
    """The :class:`StorageFault` for ``exc`` raised while ``doing`` something to the log at
    ``path`` (``exc`` itself if it is one), or None when ``exc`` is not a storage error."""
    if isinstance(exc, StorageFault):
        return exc
    if not is_storage_error(exc):
        return None
    if isinstance(exc, OSError):
        reason = exc.strerror or str(exc)
        if exc.filename is not None and str(exc.filename) != str(path):
            reason += f" ({exc.filename})"
    else:
        reason = str(exc)
    return StorageFault(path, reason, doing, _space_hint(Path(path)))


def _space_hint(path: Path) -> str:
    """What the file system says about the log's folder, when that explains a fault: read-only,
    or no space left. Empty when it says nothing useful (or cannot be asked)."""
    try:
        st = os.statvfs(path.parent)
    except OSError:
        return ""
    if st.f_flag & os.ST_RDONLY:
        return "; the file system is mounted read-only"
    if st.f_bavail == 0:
        return "; no space left on the file system"
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY:  # `ulimit -f`: a write past it fails with EFBIG
        sizes = [os.stat(f).st_size for f in (path, Path(f"{path}-wal")) if f.exists()]
        if sizes and max(sizes) + 65536 >= limit:
            return f"; the log reached this process's file size limit (ulimit -f: {limit} bytes)"
    return ""


def guarded(doing):
    """A RunLog method whose storage errors become :class:`StorageFault` naming the log file
    and what it was doing: ``doing``, or ``doing(*args, **kw)`` (the method's own arguments,
    called only on a fault)."""
    def wrap(fn):
        @functools.wraps(fn)
        def method(self, *args, **kw):
            try:
                return fn(self, *args, **kw)
            except (sqlite3.OperationalError, OSError) as exc:
                what = doing(*args, **kw) if callable(doing) else doing
                fault = storage_fault(self.path, exc, what)
                if fault is None:
                    raise
                raise fault from exc
        return method
    return wrap


def rollback(db: sqlite3.Connection) -> None:
    """Roll back the open transaction, if SQLite has not already (it does by itself after some
    errors: disk full, I/O error); a rollback that fails cannot hide the error that caused it."""
    if db.in_transaction:
        try:
            db.execute("ROLLBACK")
        except sqlite3.Error:
            pass


class Transaction:
    """BEGIN IMMEDIATE ... COMMIT, rolled back on error (so a failure never half-logs)."""

    def __init__(self, db: sqlite3.Connection):
        self.db = db

    def __enter__(self):
        self.db.execute("BEGIN IMMEDIATE")
        return self.db

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self.db.execute("COMMIT")
            except BaseException:
                rollback(self.db)  # a COMMIT that fails (disk full) may leave it open
                raise
        else:
            rollback(self.db)
        return False

"""The run log: schema, exactly-once frames, events, WAL durability after SIGKILL, no stale lock."""
from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import pytest

from bench.store.runlog import FRAME_COLUMNS, RunLog, RunLogError, content_hash, software_versions


def _frame(repeat, idx, **kw):
    rec = {"repeat": repeat, "idx": idx, "kind": "image", "target_ew": 1e-3 * idx,
           "target_ns": -2e-3 * idx, "enc_err_urad": 3.0 + idx, "settle_ok": 1}
    rec.update(kw)
    return rec


@pytest.fixture
def log(tmp_path):
    with RunLog(tmp_path / "runlog.sqlite") as lg:
        yield lg


def _start(log, text="name = 'x'\n"):
    return log.start_run(scene_path="scenes/x.toml", scene_text=text, rig_text="sim", planned_frames=5)


def test_wal_mode_and_synchronous(tmp_path):
    with RunLog(tmp_path / "a.sqlite") as lg:
        assert lg._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert lg._db.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL
    with RunLog(tmp_path / "b.sqlite", synchronous="FULL") as lg:
        assert lg._db.execute("PRAGMA synchronous").fetchone()[0] == 2
    with pytest.raises(RunLogError, match="synchronous must be NORMAL or FULL"):
        RunLog(tmp_path / "c.sqlite", synchronous="OFF")


def test_run_row_holds_scene_rig_versions_and_status(log):
    rid = _start(log, "name = 'disk'\n")
    assert rid == 1
    row = log.run(rid)
    assert row["status"] == "running" and row["stop"] is None
    assert row["scene_text"] == "name = 'disk'\n"
    assert row["scene_hash"] == content_hash("name = 'disk'\n")
    assert len(row["scene_hash"]) == 64
    assert row["rig_text"] == "sim" and row["planned_frames"] == 5
    assert set(row["versions"]) >= {"scanbench", "numpy", "pymodbus", "python-can", "canopen", "python"}
    assert row["versions"]["pymodbus"] == "3.11.4"
    log.finish(rid, "aborted", "SIGINT")
    row = log.run(rid)
    assert (row["status"], row["reason"]) == ("aborted", "SIGINT")
    assert row["stop"] >= row["start"]
    assert _start(log) == 2
    with pytest.raises(RunLogError, match="no run 99"):
        log.run(99)
    with pytest.raises(RunLogError, match="status must be one of"):
        log.set_status(rid, "paused")


def test_software_versions_do_not_import_protocol_libraries():
    code = ("import sys; from bench.store.runlog import software_versions as v; d = v(); "
            "print(sorted(m for m in ('pymodbus', 'can', 'canopen', 'serial') if m in sys.modules), d['python-can'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["[]", "4.6.1"]
    assert software_versions()["python"] == ".".join(map(str, sys.version_info[:3]))


def test_each_frame_logged_exactly_once(log):
    rid = _start(log)
    assert log.log_frame(rid, _frame(0, 0), samples=[(0.1, 5, 6), (0.2, 7, 8)]) is True
    assert log.log_frame(rid, _frame(0, 0, enc_err_urad=99.0)) is False   # resumed duplicate
    assert log.log_frame(rid, _frame(1, 0)) is True                       # next repeat
    assert log.frame_count(rid) == 2
    assert log.done_keys(rid) == {(0, 0), (1, 0)}
    frames = log.frames(rid, ["repeat", "idx", "enc_err_urad"])
    assert frames == [{"repeat": 0, "idx": 0, "enc_err_urad": 3.0},
                      {"repeat": 1, "idx": 0, "enc_err_urad": 3.0}]
    assert log.samples(rid, 0, 0) == [(0, 0, 0.1, 5, 6), (0, 0, 0.2, 7, 8)]
    with pytest.raises(RunLogError, match="unknown frame field"):
        log.log_frame(rid, {"repeat": 0, "idx": 3, "bogus": 1})
    assert log.frame_count(rid) == 2  # the failed insert left nothing


def test_a_frame_is_committed_when_log_frame_returns_with_or_without_samples(log):
    """log_frame's two paths (no samples: one autocommit INSERT; samples: BEGIN IMMEDIATE ...
    COMMIT) both leave the frame committed, as another connection sees at once; a new log's
    pages are PAGE_SIZE; and a frame is never folded into a transaction left open on the
    connection (it is refused there, as BEGIN refuses, and the open one is the caller's)."""
    from bench.store.runlog import PAGE_SIZE

    rid = _start(log)
    other = sqlite3.connect(str(log.path))
    try:
        assert log.log_frame(rid, _frame(0, 0)) is True
        assert not log._db.in_transaction
        assert other.execute("SELECT COUNT(*) FROM frames").fetchone()[0] == 1
        assert log.log_frame(rid, _frame(0, 1), samples=[(0.1, 5, 6)]) is True
        assert not log._db.in_transaction
        assert other.execute("SELECT COUNT(*) FROM frames").fetchone()[0] == 2
        assert other.execute("SELECT COUNT(*) FROM samples").fetchone()[0] == 1
        assert log._db.execute("PRAGMA page_size").fetchone()[0] == PAGE_SIZE == 1024
        log._db.execute("BEGIN")
        with pytest.raises(sqlite3.OperationalError, match="within a transaction"):
            log.log_frame(rid, _frame(0, 2))
        assert log._db.in_transaction           # the caller's transaction, untouched
        log._db.execute("ROLLBACK")
        assert other.execute("SELECT COUNT(*) FROM frames").fetchone()[0] == 2
    finally:
        other.close()


def test_batched_frames_and_rows(log):
    rid = _start(log)
    assert log.log_frames(rid, [_frame(0, i) for i in range(100)]) == 100
    assert log.log_frames(rid, [_frame(0, i) for i in range(95, 105)]) == 5
    row = tuple(None for _ in FRAME_COLUMNS)
    rows = [(0, 200 + i) + row[2:] for i in range(10)]
    assert log.log_rows(rid, rows) == 10
    assert log.frame_count(rid) == 115


def test_events_in_order(log):
    rid = _start(log)
    log.event(rid, "pause", "PAUSE file present", t=1.5)
    log.event(rid, "resume", "PAUSE file removed", t=2.5)
    log.event(rid, "fault", "ns: stall")
    ev = log.events(rid)
    assert [e["kind"] for e in ev] == ["pause", "resume", "fault"]
    assert ev[0]["t"] == 1.5 and ev[1]["message"] == "PAUSE file removed"
    assert [e["message"] for e in log.events(rid, "fault")] == ["ns: stall"]


_WRITER = textwrap.dedent("""
    import sys
    from bench.store.runlog import RunLog
    log = RunLog(sys.argv[1])
    rid = log.start_run(scene_path="s.toml", scene_text="t", rig_text="r")
    i = 0
    while True:
        log.log_frame(rid, {"repeat": 0, "idx": i, "kind": "image", "enc_err_urad": float(i)},
                      samples=[(0.0, i, i)])
        i += 1
        if i == 50:
            print("ready", flush=True)
""")


def test_sigkill_loses_at_most_the_frame_in_flight(tmp_path):
    path = tmp_path / "runlog.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.2)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    with RunLog(path) as log:  # opens at once: no stale lock
        assert log.integrity_check() == "ok"
        n = log.frame_count(1)
        assert n >= 50
        # frames are contiguous 0..n-1: nothing committed was lost, nothing half-written
        assert log.done_keys(1) == {(0, i) for i in range(n)}
        assert len(log.samples(1)) == n
        assert log.run(1)["status"] == "running"  # the killed run is recognisable
        log.finish(1, "aborted", "killed")
        assert log.run(1)["status"] == "aborted"


_HOLDER = textwrap.dedent("""
    import sqlite3, sys
    from bench.store.runlog import RunLog
    log = RunLog(sys.argv[1])
    rid = log.start_run(scene_path="s.toml", scene_text="t", rig_text="r")
    log._db.execute("BEGIN IMMEDIATE")   # a write transaction left open by the dying run
    log._db.execute("INSERT INTO events VALUES (1, 0, 0, 'x', 'uncommitted')")
    print("holding", flush=True)
    sys.stdin.read()
""")


def test_log_left_by_a_killed_writer_is_not_locked(tmp_path):
    path = tmp_path / "runlog.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(path)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "holding"
        # while it lives, its write lock is real (a reader still reads, thanks to WAL)
        with RunLog(path) as live:
            assert live.run(1)["status"] == "running"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdin.close()
        proc.stdout.close()
    db = sqlite3.connect(str(path), timeout=0)  # no waiting: a stale lock would fail here
    db.execute("BEGIN IMMEDIATE")
    db.execute("ROLLBACK")
    db.close()
    with RunLog(path) as log:
        assert log.events(1) == []  # the uncommitted event died with the process
        log.event(1, "resumed", "after kill")
        assert log.integrity_check() == "ok"
        assert [e["kind"] for e in log.events(1)] == ["resumed"]


def test_a_file_that_is_not_a_run_log(tmp_path, capsys):
    bad = tmp_path / "notes.sqlite"
    bad.write_bytes(b"this is not a database, just some text that is long enough" * 20)
    with pytest.raises(RunLogError, match=r"notes.sqlite: not a run log \(file is not a database\)"):
        RunLog(bad)
    from bench.cli import main
    assert main(["report", "1", "--log", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"bench: {bad}: not a run log") and err.count("\n") == 1


def test_another_programs_sqlite_file_is_refused_untouched(tmp_path, capsys):
    # was: the run-log schema was created inside it and its journal switched to WAL
    other = tmp_path / "inventory.sqlite"
    db = sqlite3.connect(str(other))
    db.execute("CREATE TABLE parts (name TEXT)")
    db.execute("INSERT INTO parts VALUES ('mirror')")
    db.commit()
    db.close()
    before = other.read_bytes()
    with pytest.raises(RunLogError, match=r"inventory.sqlite: not a run log \(it holds 'parts'\)"):
        RunLog(other)
    assert other.read_bytes() == before
    db = sqlite3.connect(str(other))
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "delete"
    assert [r[0] for r in db.execute("SELECT name FROM sqlite_master")] == ["parts"]
    db.close()
    from bench.cli import main
    assert main(["calibrate", "last", "--log", str(other)]) == 2
    err = capsys.readouterr().err
    assert err == f"bench: {other}: not a run log (it holds 'parts')\n"


def test_a_log_with_part_of_the_schema_is_completed(tmp_path):
    part = tmp_path / "runlog.sqlite"
    db = sqlite3.connect(str(part))
    db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
    db.commit()
    db.close()
    with RunLog(part) as log:
        assert _start(log) == 1 and log.frame_count(1) == 0


def test_writes_to_a_read_only_database_are_storage_faults_naming_the_file(tmp_path):
    # SQLite itself refusing (a mode=ro connection in place of the log's own: "attempt to
    # write a readonly database"), through the log's real write paths
    from bench.errors import EXIT_STORAGE, InputError, StorageFault

    path = tmp_path / "runlog.sqlite"
    with RunLog(path) as log:
        rid = _start(log)
        log.log_frame(rid, _frame(0, 0), samples=[(0.1, 5, 6)])
        log.log_frame(rid, _frame(0, 1))
        rw, log._db = log._db, sqlite3.connect(f"file:{path}?mode=ro", uri=True, isolation_level=None)
        log._db.row_factory = sqlite3.Row
        try:
            with pytest.raises(StorageFault) as info:
                log.log_frame(rid, _frame(0, 2), samples=[(0.3, 1, 2)])
            assert str(info.value) == (f"storage fault: {path}: attempt to write a readonly "
                                       f"database (logging frame 2 repeat 0 of run {rid})")
            assert info.value.exit_code == EXIT_STORAGE == 4
            assert not isinstance(info.value, InputError)  # not bad input: exit 4, not 2
            assert not log._db.in_transaction  # rolled back: the next write starts clean
            with pytest.raises(StorageFault, match=rf"readonly database \(marking run {rid} aborted\)$"):
                log.finish(rid, "aborted", "x")
            with pytest.raises(StorageFault, match=rf"\(logging a fault event of run {rid}\)$"):
                log.event(rid, "fault", "x")
            with pytest.raises(StorageFault, match=r"\(creating a run\)$"):
                _start(log)
            assert log.frame_count(rid) == 2  # reading still works; what was committed stays
        finally:
            log._db.close()
            log._db = rw
        assert log.run(rid)["status"] == "running"


def test_only_full_io_error_read_only_and_cannot_open_are_storage_errors():
    from bench.store.runlog import is_storage_error

    for text in ("database or disk is full", "disk I/O error", "attempt to write a readonly database",
                 "unable to open database file"):
        assert is_storage_error(sqlite3.OperationalError(text)), text
    assert is_storage_error(OSError(28, "No space left on device"))
    for text in ("database is locked", "no such table: frames", "cannot start a transaction"):
        assert not is_storage_error(sqlite3.OperationalError(text)), text
    assert not is_storage_error(sqlite3.IntegrityError("UNIQUE constraint failed"))


def test_a_folder_in_place_of_the_log_is_bad_input_not_a_storage_fault(tmp_path):
    (tmp_path / "runlog.sqlite").mkdir()
    with pytest.raises(RunLogError, match=r"runlog.sqlite: not a run log \(not a regular file\)$"):
        RunLog(tmp_path / "runlog.sqlite")

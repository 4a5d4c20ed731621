"""Upgrades lose nothing: tests/fixtures/runlog-schema1.sqlite was written by scanbench 0.1.0
(commit ddab755, schema 1: run 1 a completed point stare, run 2 a sector scan killed after 6 of
its 19 frames). Today's code reports it, resumes it to completion, and refuses a log from a
newer schema rather than misread it. Re-run these after every schema change."""
from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import pytest

from bench.cli import main
from bench.store.runlog import SCHEMA_VERSION, RunLog, RunLogError

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "runlog-schema1.sqlite"


@pytest.fixture
def old_log(tmp_path):
    out = tmp_path / "runs"
    out.mkdir()
    shutil.copy(FIXTURE, out / "runlog.sqlite")
    return out / "runlog.sqlite"


def test_the_fixture_is_what_it_says():
    con = sqlite3.connect(f"file:{FIXTURE}?mode=ro", uri=True)
    try:
        assert con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone() == ("1",)
        runs = con.execute("SELECT id, status, planned_frames FROM runs ORDER BY id").fetchall()
        frames = con.execute("SELECT run_id, COUNT(*) FROM frames GROUP BY run_id").fetchall()
    finally:
        con.close()
    assert runs == [(1, "completed", 20), (2, "running", 19)] and frames == [(1, 20), (2, 6)]


def test_a_schema_1_log_is_reported(old_log, tmp_path, capsys):
    assert main(["report", "1", "--log", str(old_log), "--out", str(tmp_path / "rep")]) == 0
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert summary["summary"]["frames"] == 20 and summary["verdict"]["passed"] is True
    assert summary["bus"] is None and summary["traces"] == []   # schema 1 counted no bus work
    assert "run 1 (completed): PASS" in capsys.readouterr().out


def test_a_schema_1_run_killed_mid_scan_resumes_to_completion(old_log, tmp_path, capsys):
    with RunLog(old_log) as log:
        scene_text = log.run(2)["scene_text"]
    scene = tmp_path / "sector.toml"  # the scene as it was logged (the resume checks its hash)
    scene.write_text(scene_text)
    code = main(["scan", str(scene), "--out", str(old_log.parent), "--resume", "2"])
    assert code in (0, 1), capsys.readouterr().err
    with RunLog(old_log) as log:
        assert log.run(2)["status"] == "completed" and log.frame_count(2) == 19
        assert len(log.events(2, "resumed")) == 1
        assert log.frame_count(1) == 20  # the other run untouched
        # schema 2: the resumed part's bus counts are logged; the old part had none
        assert log.schema_version == SCHEMA_VERSION == 3
        bus = log.bus(2)
        assert bus is not None and bus["transactions"] > 0 and bus["wire_s"] > 0
        assert log.bus(1) is None


def test_a_log_from_a_newer_schema_is_refused_not_misread(old_log, capsys):
    con = sqlite3.connect(old_log)
    con.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(SCHEMA_VERSION + 1),))
    con.commit()
    con.close()
    want = rf"schema {SCHEMA_VERSION + 1}\); this one reads up to schema {SCHEMA_VERSION}:"
    with pytest.raises(RunLogError, match=want):
        RunLog(old_log)
    assert main(["report", "1", "--log", str(old_log)]) == 2
    line, = capsys.readouterr().err.splitlines()
    assert f"schema {SCHEMA_VERSION + 1}" in line and "newer scanbench" in line


def test_an_older_log_is_migrated_step_by_step_when_opened(old_log, monkeypatch):
    """The migration machinery, exercised with a stand-in next schema: each step runs once,
    in order, in its own transaction, and the log says which version it is after."""
    from bench.store import schema

    steps = []

    def to_next(db):
        steps.append("1->2")
        db.execute("ALTER TABLE runs ADD COLUMN note TEXT")

    monkeypatch.setattr(schema, "SCHEMA_VERSION", 2)
    monkeypatch.setattr(schema, "MIGRATIONS", {1: to_next})
    with RunLog(old_log) as log:
        assert log.schema_version == 2 and log.frame_count(2) == 6
    with RunLog(old_log) as log:  # already migrated: not again
        assert log.schema_version == 2
    assert steps == ["1->2"]
    con = sqlite3.connect(old_log)
    try:
        assert con.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone() == ("2",)
        assert "note" in [r[1] for r in con.execute("PRAGMA table_info(runs)")]
    finally:
        con.close()

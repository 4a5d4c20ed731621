"""The CLI's own contract: usage errors are one line and exit 2."""
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli import main


def test_unknown_command_exits_2_with_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("bench: ")
    assert len(err.strip().splitlines()) == 1


def test_version_flag():
    out = subprocess.run([sys.executable, "-m", "bench.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0
    assert out.stdout.strip().startswith("bench 0.")


def test_closed_pipe_is_not_a_traceback():
    # `bench plan SCENE | head -1`: the reader leaves early; bench must exit quietly, 141.
    # The read end is closed before bench writes (it plans first), so the write must fail:
    # pipes here may buffer far more than 64 kB, so "read a line, then close" can let a
    # whole plan through and exit 0, testing nothing.
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "plan", "scenes/calibration_grid.toml"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=str(Path(__file__).resolve().parents[2]))
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.stderr.close()
    assert proc.wait(timeout=60) == 141, err
    assert err == ""


@pytest.mark.parametrize("argv, where", [
    (["report", "99999999999999999999"], "argument RUN: must be a run id from 1 to"),
    (["report", "0"], "argument RUN: must be a run id from 1 to"),
    (["scan", "scenes/point.toml", "--resume", "9223372036854775808"], "argument --resume:"),
    (["calibrate", "9223372036854775808"], "RUN: must be a run id from 1 to"),
    (["calibrate", "-1"], "RUN: must be a run id from 1 to"),
    (["sim", "serve", "--seed", "99999999999999999999999"], "argument --seed: must be from 0 to"),
])
def test_run_ids_and_seeds_beyond_sqlite_integers_exit_2(tmp_path, capsys, argv, where):
    """Run ids are SQLite rowids: one beyond 2**63 - 1 cannot exist, and is refused as input
    (was: an OverflowError traceback from the SQLite driver)."""
    argv = argv + (["--log", str(tmp_path / "runlog.sqlite")] if argv[0] in ("report", "calibrate") else [])
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, err
    line, = err.splitlines()
    assert line.startswith("bench: ") and where in line, line
    assert not (tmp_path / "runlog.sqlite").exists()

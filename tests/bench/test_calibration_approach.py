"""A calibration records the approach it was fitted with, and a scan that uses another
approach is warned (stderr and a ``warning`` event): the commanded index offsets carry half
the backlash dead band of the calibration run's approach."""
from pathlib import Path

import pytest

from bench.scene.config import load_calibration
from bench.cli import main
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def direct_calibration(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cal")
    grid = tmp / "grid.toml"
    grid.write_text((ROOT / "scenes" / "calibration_grid.toml").read_text())
    assert main(["scan", str(grid), "--out", str(tmp / "runs")]) == 0
    cal = tmp / "cal.toml"
    assert main(["calibrate", "1", "--log", str(tmp / "runs" / "runlog.sqlite"),
                 "--out", str(cal)]) == 0
    return cal


def _point(tmp_path, approach):
    text = (ROOT / "scenes" / "point.toml").read_text()
    text = text.replace("[scan]\nrepeats = 20", f'[scan]\nrepeats = 3\napproach = "{approach}"'
                        if approach != "direct" else "[scan]\nrepeats = 3")
    p = tmp_path / f"point_{approach}.toml"
    p.write_text(text)
    return p


def test_calibration_file_records_its_approach(direct_calibration):
    assert load_calibration(direct_calibration).provenance["approach"] == "direct"
    assert 'approach = "direct"' in direct_calibration.read_text()


@pytest.mark.parametrize("approach, warned", [("positive", True), ("direct", False)])
def test_scan_with_another_approach_is_warned(direct_calibration, tmp_path, capsys, approach, warned):
    out = tmp_path / "runs"
    code = main(["scan", str(_point(tmp_path, approach)), "--out", str(out),
                 "--calibration", str(direct_calibration)])
    assert code in (0, 1)
    err = capsys.readouterr().err
    with RunLog(out / "runlog.sqlite") as log:
        events = log.events(1, "warning")
    if warned:
        line = next(ln for ln in err.splitlines() if ln.startswith("warning: calibration "))
        assert 'fitted with approach = "direct", this scan uses approach = "positive"' in line
        assert len(events) == 1 and events[0]["message"] in line
    else:
        assert "warning: calibration" not in err
        assert events == []

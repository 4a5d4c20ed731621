"""Acceptance: the full Earth disk scene meets its criteria on the bench.

An ordinary pytest test using the scanbench plugin's fixtures. Simulated rig by default;
on a real bench pass the rig file, and let pytest write the JUnit XML:

    pytest acceptance/ --rig rigs/lab.toml --bench-out runs/acceptance --junitxml=acceptance.xml

The run id, exit code, verdict, failing frames (count and the first ids, repeat/index) and
error statistics are recorded as JUnit properties, and the run is in
<bench-out>/runlog.sqlite for `bench report RUN --log ...` (frames.csv and index.html say
which frames failed which criterion, and why).
"""
from pathlib import Path

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "full_disk.toml"


def test_full_disk_meets_its_criteria(run_scene):
    result = run_scene(SCENE)
    assert result.status == "completed", result.reason
    assert result.frames_logged == result.frames_planned
    assert result.failing_frames == (), result.describe()  # each frame meets max_urad, rotation, time
    assert result.passed and result.exit_code == 0, result.describe()

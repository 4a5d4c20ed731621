"""The type checker is clean over bench/, drivers/ and fakes/ (mypy, pinned in constraints.txt,
configured in pyproject.toml's [tool.mypy]); .ci/run runs it as part of the suite."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # a cold mypy run over the three packages: ~15 s
def test_mypy_is_clean(tmp_path):
    out = subprocess.run([sys.executable, "-m", "mypy", "--cache-dir", str(tmp_path / "cache"),
                          "--config-file", str(ROOT / "pyproject.toml")],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0 and "Success: no issues found" in out.stdout, out.stdout + out.stderr

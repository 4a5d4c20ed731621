"""The one-way layering of docs/architecture.md §2, checked by import-linter on the real import graph."""
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_hold():
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or "lint-imports"
    out = subprocess.run([exe, str(ROOT / "pyproject.toml")], cwd=ROOT,
                         capture_output=True, text=True)
    assert "Contracts: 4 kept, 0 broken." in out.stdout, out.stdout + out.stderr
    assert out.returncode == 0

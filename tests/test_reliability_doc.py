"""Every test RELIABILITY.md names exists: `file.py::test_name` (and `::test_other` after it in
the same cell) is a test function in that file under tests/."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _named() -> list[tuple[str, str]]:
    out = []
    for line in (ROOT / "RELIABILITY.md").read_text(encoding="utf-8").splitlines():
        for cell in line.split("|"):
            current = None
            for m in re.finditer(r"`([\w/]+\.py)?::(test_\w+)(?:\[[^\]`]*\])?`", cell):
                current = m.group(1) or current
                if current is not None:
                    out.append((current, m.group(2)))
    return out


def test_reliability_md_names_only_tests_that_exist():
    named = _named()
    assert len(named) > 30
    missing = []
    for file, test in named:
        hits = [p for p in (ROOT / "tests").rglob(Path(file).name) if str(p).endswith(file)]
        if not hits or not any(re.search(rf"^def {test}\(", p.read_text(), re.M) for p in hits):
            missing.append(f"{file}::{test}")
    assert not missing, missing

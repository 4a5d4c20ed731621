"""The suite runs with pinned packages: constraints.txt pins every dependency and test extra
at one exact version, and .ci/run runs exactly the README's test command with it."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _name(req: str) -> str:
    return re.split(r"[\s\[<>=!~;]", req.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^\s=]+)", line)
            assert m, f"constraints.txt: {line!r} is not an exact pin"
            pins[m.group(1).lower().replace("_", "-")] = m.group(2)
    return pins


def test_every_dependency_and_test_extra_is_pinned_exactly():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = project["dependencies"] + project["optional-dependencies"]["test"]
    pins = _pins()
    missing = sorted(_name(r) for r in wanted if _name(r) not in pins)
    assert not missing, f"not pinned in constraints.txt: {missing}"


def test_ci_runs_the_readme_test_command_with_the_constraints():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    cmd = next(line.strip() for line in ci.splitlines() if line.startswith("python3 -m venv"))
    assert f"    {cmd}\n" in readme, cmd
    assert "-c constraints.txt" in cmd

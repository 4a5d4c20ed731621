"""The README's layout section matches the tree: every file and folder it names exists, and
every package of bench/, drivers/ and fakes/ is named in it."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _layout_block() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Layout and development"):]
    return section[section.index("```") + 3:section.index("```", section.index("```") + 3)]


def _entries():
    top = None
    for line in _layout_block().splitlines():
        head = re.match(r"^(\w+)/\s", line)
        if head:
            top = head.group(1)
        if top in ("bench", "drivers", "fakes"):
            for name in re.findall(r"(?<![\w./`-])([\w]+(?:\.py|/))", line):
                yield top, name


def test_every_name_in_the_layout_exists():
    entries = list(_entries())
    assert len(entries) > 30
    missing = []
    for top, name in entries:
        if name == f"{top}/":
            continue
        found = list((ROOT / top).rglob(name.rstrip("/")))
        if not any(p.is_dir() if name.endswith("/") else p.is_file() for p in found):
            missing.append(f"{top}: {name}")
    assert missing == []


def test_every_package_is_in_the_layout():
    named = {(top, name.rstrip("/")) for top, name in _entries() if name.endswith("/")}
    packages = [p for top in ("bench", "drivers", "fakes") for p in (ROOT / top).rglob("__init__.py")
                if ".venv" not in p.parts and p.parent != ROOT / top]
    assert packages
    left_out = [str(p.parent.relative_to(ROOT)) for p in packages
                if (p.parent.relative_to(ROOT).parts[0], p.parent.name) not in named]
    assert left_out == []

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
    import tomllib

    n = len(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"])
    assert n >= 10  # the package layering and the stages of the flow inside bench
    assert f"Contracts: {n} kept, 0 broken." in out.stdout, out.stdout + out.stderr
    assert out.returncode == 0


# Import cycles allowed: none (the last, bench.analysis.calibrate <-> bench.scene.config, went when the
# calibration file's loader moved into bench.scene.config beside the scenes that name it).
KNOWN_CYCLES: set = set()


def test_no_new_import_cycles():
    """No module imports (directly or not, function-level imports included) a module that
    imports it back: the package graph has no cycle."""
    import grimp

    graph = grimp.build_graph("bench", "drivers", "fakes")
    cycles = set()
    for m in graph.modules:
        for imp in graph.find_modules_directly_imported_by(m):
            if imp != m and graph.chain_exists(importer=imp, imported=m):
                cycles.add(tuple(sorted((m, imp))))
    assert cycles <= KNOWN_CYCLES, sorted(cycles - KNOWN_CYCLES)

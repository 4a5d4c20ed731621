"""The one-way layering of docs/architecture.md §2, checked by import-linter on the real import graph."""
import os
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
    assert n >= 13  # the package layering, the stages of the flow inside bench, the protocol packages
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


def test_each_eds_file_is_shipped_once_as_package_data(tmp_path):
    """One copy of each EDS (devicedata/eds), the very files drivers and fakes read, and listed
    as package data so that a regular install carries them beside drivers/ and fakes/."""
    from drivers.canopen.node import CIA402_EDS, CIA406_EDS
    from fakes.canopen import DRIVE_EDS, ENCODER_EDS
    assert (CIA402_EDS, CIA406_EDS) == (DRIVE_EDS, ENCODER_EDS)
    assert CIA402_EDS.is_file() and CIA406_EDS.is_file()
    shipped = [p.relative_to(ROOT) for p in ROOT.rglob("*.eds")
               if not {".venv", "build"} & set(p.relative_to(ROOT).parts)]
    assert sorted(map(str, shipped)) == ["devicedata/eds/cia402_drive.eds", "devicedata/eds/cia406_encoder.eds"]
    # what setuptools installs (build_py: packages and their package data), and that the
    # installed drivers and fakes find the files there by the same relative path
    out = subprocess.run([sys.executable, "-c", "import setuptools; setuptools.setup()", "-q",
                          "build_py", "--build-lib", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    code = ("import drivers.canopen.node as d, fakes.canopen.node as f; "
            "print(d.CIA402_EDS.is_file() and f.DRIVE_EDS.is_file(), d.EDS_DIR)")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(tmp_path)})
    assert out.stdout.split() == ["True", str(tmp_path / "devicedata" / "eds")], out.stdout + out.stderr

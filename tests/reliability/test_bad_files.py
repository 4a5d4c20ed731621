"""Input files that are not small TOML texts: larger than 1 MiB (``/dev/zero``, a log given by
mistake), binary, not UTF-8, or nested beyond the TOML parser's recursion limit. As a scene, a
rig or a Modbus profile each gives exit 2 with one line naming the file, no traceback, nothing
opened, and never reads without end (``/dev/zero`` would grow to gigabytes)."""
from __future__ import annotations

import resource
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import files
from drivers.errors import ConfigurationError
from drivers.modbus import load_profile
from reliability_harness import run_cli

ROOT = Path(__file__).resolve().parents[2]
POINT = ROOT / "scenes" / "point.toml"
HYP = settings(max_examples=40, deadline=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture])






def _refused(code, err, path, words):
    assert code == 2, err
    line, = err.splitlines()
    assert line.startswith(f"bench: {path}") and words in line, line
    assert "Traceback" not in err


def _as(which: str, path: Path, tmp_path: Path) -> list[str]:
    if which == "scene":
        return ["plan", str(path)]
    return ["plan", str(POINT), "--rig", str(path)]


@pytest.mark.parametrize("which", ["scene", "rig"])
def test_dev_zero_is_refused_without_reading_it_all(no_rig_opened, tmp_path, which):
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, hard))  # reading /dev/zero whole would hit it
    try:
        code, out, err = run_cli(_as(which, Path("/dev/zero"), tmp_path))
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    _refused(code, err, "/dev/zero", "larger than the 1024 KiB")
    assert no_rig_opened == []


@pytest.mark.parametrize("which", ["scene", "rig"])
def test_a_file_over_one_mib_is_refused_naming_the_bound(no_rig_opened, tmp_path, which):
    p = tmp_path / "big.toml"
    p.write_text(POINT.read_text() + "#" * files.MAX_INPUT_BYTES + "\n")
    code, out, err = run_cli(_as(which, p, tmp_path))
    _refused(code, err, str(p), f"MAX_INPUT_BYTES = {files.MAX_INPUT_BYTES}")


def test_a_file_of_exactly_the_bound_is_read(tmp_path):
    p = tmp_path / "edge.toml"
    text = POINT.read_text()
    p.write_text(text + "#" * (files.MAX_INPUT_BYTES - len(text.encode()) - 1) + "\n")
    assert p.stat().st_size == files.MAX_INPUT_BYTES
    code, out, err = run_cli(["plan", str(p)])
    assert code == 0, err


@HYP
@given(which=st.sampled_from(["scene", "rig"]), depth=st.integers(1_000, 200_000),
       kind=st.sampled_from(["array", "table"]))
def test_deeply_nested_toml_is_refused(no_rig_opened, tmp_path, which, depth, kind):
    p = tmp_path / f"nested-{which}.toml"
    if kind == "array":
        p.write_text("a = " + "[" * depth + "]" * depth + "\n")
    else:
        p.write_text("a = " + "{b = " * depth + "1" + "}" * depth + "\n")
    code, out, err = run_cli(_as(which, p, tmp_path))
    assert code == 2, err
    line, = err.splitlines()
    # beyond the recursion limit it is "nested too deeply"; an oversized file is refused first
    assert line.startswith(f"bench: {p}") and ("nested too deeply" in line
                                              or "larger than" in line), line
    assert no_rig_opened == []


@HYP
@given(which=st.sampled_from(["scene", "rig"]), blob=st.binary(min_size=1, max_size=2000))
def test_binary_files_are_refused_naming_the_file(no_rig_opened, tmp_path, which, blob):
    p = tmp_path / f"blob-{which}.toml"
    p.write_bytes(blob)
    code, out, err = run_cli(_as(which, p, tmp_path))
    assert code == 2, err
    line, = err.splitlines()
    assert line.startswith(f"bench: {p}") and "Traceback" not in err, line
    assert no_rig_opened == []


@pytest.mark.parametrize("make, words", [
    (lambda p: Path("/dev/zero"), "larger than the 1024 KiB"),
    (lambda p: (p.write_bytes(b'[device]\nkind = "\xff"\n'), p)[1], "must be UTF-8) (line 2)"),
    (lambda p: (p.write_text("a = " + "[" * 50_000 + "]" * 50_000), p)[1], "nested too deeply"),
    (lambda p: (p.write_text("[device\n"), p)[1], "TOML syntax error"),
])
def test_bad_profile_files_are_configuration_errors(tmp_path, make, words):
    path = make(tmp_path / "lab_profile.toml")
    with pytest.raises(ConfigurationError) as exc:
        load_profile(str(path))
    assert words in str(exc.value) and str(path) in str(exc.value)

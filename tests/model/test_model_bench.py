"""The benchmark script runs in quick mode, prints every row and exits 0 (timings are not checked)."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "model_bench.py"
ROWS = [
    "numpy sin+cos of beta and alpha (allocating)", "numpy sin+cos of beta and alpha (out=)",
    "model: Mirror.forward(beta, alpha).los", "model, numpy path (numba off)",
    "paper closed form, corrected (naive numpy)",
    "per-point P = C M Cᵀ, 3x3 matmul", "plain Python loop",
    "forward >= 20 M LOS/s on one core", "forward within 3x of numpy sin+cos", "inverse within 2x of forward",
    "memory, forward of 500,000 points", "memory, inverse of 500,000 points",
    "memory, pointing_error of 500,000 points", "memory, earth_point of 500,000 points",
    "libm sincos, single pass (compiled C loop)", "floors: numpy sin+cos = four passes",
    "closed form: Mirror.inverse", "double angle (mech = optical/2)", "first-order linearisation (J at 0)",
    "lookup table 11x11, bilinear", "lookup table 41x41, bilinear", "lookup table 161x161, bilinear",
    "Newton from double angle, 1 iter", "Newton from double angle, 2 iter", "Newton from double angle, 3 iter",
]


@pytest.fixture(scope="module")
def output():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_prints_every_row_and_the_machine(output):
    for row in ROWS:
        assert row in output, row
    assert output.startswith("machine: ")
    assert "numpy " in output and "BLAS " in output
    assert len(re.findall(r"\b(PASS|FAIL)\b", output)) == 7


def test_names_the_path_it_measured(output):
    path = next(ln for ln in output.splitlines() if ln.startswith("path: "))
    assert path.startswith(("path: numba kernel (numba ", "path: numpy (numba not importable"))
    short = "numba kernel" if "numba kernel" in path else "numpy"
    assert f"model: Mirror.forward(beta, alpha).los [{short}]" in output
    for target in ("forward >= 20 M LOS/s", "inverse within 2x of forward"):
        assert f"({short}" in next(ln for ln in output.splitlines() if target in ln)
    assert f"(not a target) {short} against the numpy path: forward" in output


def test_numpy_flag_measures_the_numpy_path():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--numpy", "--n", "5000", "--mem-n", "5000"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "path: numpy (forced)" in proc.stdout
    assert "model: Mirror.forward(beta, alpha).los [numpy]" in proc.stdout


def test_single_pass_floor_is_measured_or_says_why(output):
    line = next(ln for ln in output.splitlines() if "libm sincos, single pass" in ln)
    if "not measured" in line:
        assert "compiler" in line or "failed" in line
        return
    ns_pt = float(line.split(")")[1].split()[0])
    assert 0 < ns_pt < 1e4
    assert "built now with" in output and "glibc sincos" in output
    assert "forward against the single-pass libm floor:" in output


def test_memory_is_bounded_by_the_outputs(output):
    # 5e5 points in quick mode: the fixed chunk buffers (up to 5 MB) still show, so the bound
    # here is looser than the 1.1x target of the 1e7 run; unchunked, pointing_error and
    # earth_point peaked at 3.3x and 7.6x their outputs
    for what in ("forward", "inverse", "pointing_error", "earth_point"):
        line = next(ln for ln in output.splitlines() if f"memory, {what} of" in ln)
        ratio = float(re.search(r"= ([0-9.]+)x", line).group(1))
        assert 1.0 <= ratio < 2.0, line


def _errors(output, row):
    line = next(ln for ln in output.splitlines() if ln.strip().startswith(row))
    nums = [float(x) for x in line[len(line) - len(line.lstrip()) + len(row):].split()]
    return nums[:6]  # planar max, rms, y45 max, rms, x45 max, rms (µrad)


def test_error_columns_are_plausible(output):
    closed = _errors(output, "closed form: Mirror.inverse")
    assert max(closed) < 1e-6  # the exact inverse: round-off only (1e-6 µrad = 1e-12 rad)
    double = _errors(output, "double angle (mech = optical/2)")
    assert min(double[0::2]) > 1e4  # degrees off: what the paper warns against
    lut = [_errors(output, f"lookup table {k}x{k}, bilinear")[0] for k in (11, 41, 161)]
    assert lut[0] > lut[1] > lut[2]  # bilinear error falls ~16x per 4x finer grid
    assert 8 < lut[0] / lut[1] < 32
    newton = [_errors(output, f"Newton from double angle, {k} iter")[0] for k in (1, 2, 3)]
    assert newton[0] > newton[1] > newton[2]
    assert newton[2] < 1e-3

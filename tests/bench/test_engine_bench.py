"""Smoke test of benchmarks/scan_bench.py (quick mode): it runs and reports; timings are not asserted."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_scan_bench_quick_reports_both_targets():
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "scan_bench.py"), "--quick"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    lines = p.stdout.splitlines()
    assert lines[0].startswith("machine: ") and "CPUs" in lines[0]
    assert lines[1].startswith("run 1 of full_disk.toml: 98 frames, completed")
    over = next(ln for ln in lines if ln.startswith("controller overhead: "))
    cpu = next(ln for ln in lines if ln.startswith("  engine thread CPU: "))
    assert re.search(r"inside driver calls \d+\.\d+ ms/frame", cpu)
    counts = next(ln for ln in lines if ln.startswith("  per frame: "))
    m = re.search(r"(\d+\.\d+) driver calls, (\d+\.\d+) bus transactions", counts)
    assert m and float(m.group(1)) > 0 and float(m.group(2)) >= 1   # the sim rig's links count
    log = next(ln for ln in lines if ln.startswith("logging, one transaction per frame "))
    assert "the engine's path" in log and "5000 frames, one round" in log
    batched = next(ln for ln in lines if ln.startswith("logging, batched "))
    assert "not the engine's path" in batched and not batched.endswith(("PASS", "FAIL"))
    assert over.split()[-1] in ("PASS", "FAIL") and log.split()[-1] in ("PASS", "FAIL")
    assert p.returncode == (0 if over.endswith("PASS") and log.endswith("PASS") else 1), p.stderr


def test_scan_bench_instant_reports_the_engines_own_cost_and_compare_frame_both_paths():
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "scan_bench.py"), "--quick", "--instant"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    lines = p.stdout.splitlines()
    assert lines[1].startswith("run 1 of full_disk.toml: 98 frames, completed"), p.stderr
    cmp = next(ln for ln in lines if ln.startswith("compare_frame per call "))
    assert re.search(r"scalar path \d+\.\d+ us, array path \d+\.\d+ us", cmp)
    assert "dicts identical on 98 of 98 frames" in cmp
    inst = next(ln for ln in lines if ln.startswith("instant devices, comparison on the scalar path: "))
    assert re.search(r"engine's own time \d+\.\d+ ms/frame \(target <= 0.2 ms\)  (PASS|FAIL)$", inst)
    assert any(ln.startswith("instant devices, comparison on the array path: ") for ln in lines)
    assert any("on the array path: identical" in ln for ln in lines)

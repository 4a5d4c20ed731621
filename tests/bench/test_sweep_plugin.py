"""The pytest plugin on a continuous sweep (sim-serial): the result and the JUnit properties
carry the sweep's figures (cross-scan, along-scan, smear: max and RMS) and its rate."""
from __future__ import annotations

import importlib
import math
import sys
from pathlib import Path

# pytester's in-process runs drop the modules first imported inside them (see test_plugin)
for _m in ("bench.run.engine", "bench.scene.planner", "bench.run.rig", "fakes.sim", "numpy"):
    importlib.import_module(_m)

sys.path.insert(0, str(Path(__file__).parent))
from test_plugin import _cases  # noqa: E402
from test_sweep_report import SIM_SERIAL, sweep_scene  # noqa: E402

pytest_plugins = ["pytester"]


def test_plugin_result_and_junit_properties_carry_the_sweep_figures(pytester, tmp_path):
    sweep_scene(pytester.path / "sw.toml", rate=5.0)
    pytester.makepyfile(test_sw="""
        def test_sweep(run_scene):
            r = run_scene("sw.toml")
            assert r.exit_code == 0, r.describe()
            assert r.sweep == {"rate_deg_s": r.sweep["rate_deg_s"], "rows": 3}
            assert abs(r.sweep["rate_deg_s"] - 5.0) < 5e-4   # as the E/W drive runs it
            for k in ("cross_scan_urad", "along_scan_urad", "smear_urad"):
                assert r.summary[k]["n"] == r.frames_logged == 15

        def test_step_stare(run_scene):
            r = run_scene("ss.toml")
            assert r.sweep is None and "cross_scan_urad" not in r.summary
    """)
    ss = (pytester.path / "sw.toml").read_text().replace('pattern = "sweep"\nrate_deg_s = 5.0\nsample_hz = 50\n',
                                                         'pattern = "serpentine"\n')
    assert "rate_deg_s" not in ss
    (pytester.path / "ss.toml").write_text(ss.replace("max_cross_scan_urad = 250.0\nmax_along_scan_urad = 200.0\n"
                                                      "max_smear_urad = 80.0\n", ""))
    xml, out = tmp_path / "junit.xml", tmp_path / "runs"
    res = pytester.runpytest("-p", "no:cacheprovider", f"--junitxml={xml}", "--bench-out", str(out),
                             "--rig", str(SIM_SERIAL))
    res.assert_outcomes(passed=2)
    cases = _cases(xml)
    props, plain = cases["test_sweep"][1], cases["test_step_stare"][1]
    assert abs(float(props["sweep_rate_deg_s"]) - 5.0) < 5e-4 and props["sweep_rows"] == "3"
    from bench.store.runlog import RunLog

    with RunLog(out / "runlog.sqlite", readonly=True) as log:
        frames = log.frames(int(props["run_id"]))
    # judged on the truth sensor's stream (the rig's ELCOMAT streams along the rows)
    for prefix, col in (("cross_scan", "truth_cross_urad"), ("along_scan", "truth_along_urad"),
                        ("smear", "truth_smear_urad")):
        vals = [abs(f[col]) for f in frames]
        assert float(props[f"{prefix}_max_urad"]) == round(max(vals), 3)
        assert float(props[f"{prefix}_rms_urad"]) == round(math.sqrt(sum(v * v for v in vals) / len(vals)), 3)
    assert "cross_scan_max_urad" not in plain and "sweep_rate_deg_s" not in plain
    assert "pointing_max_urad" in plain and "pointing_max_urad" in props

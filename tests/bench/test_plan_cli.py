"""``bench plan``: the printed numbers, JSON, drawing, and one-line errors with exit code 2."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli import main

ROOT = Path(__file__).resolve().parents[2]
FULL_DISK = str(ROOT / "scenes" / "full_disk.toml")


def run(capsys, *argv):
    code = main(["plan", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_full_disk_plan_output(capsys):
    code, out, err = run(capsys, FULL_DISK)
    assert code == 0 and err == ""
    lines = out.splitlines()
    assert lines[0] == (f"scene full_disk ({FULL_DISK}): region full_disk, planar mirror, "
                        f"serpentine, 1 repeat")
    assert lines[1] == "rig sim (<default simulated rig>)"
    assert lines[2] == "frames: 98 (96 image, 2 space looks) from 100 candidate positions"
    assert lines[3] == "left out: 4 (sees only space: 4)"
    assert lines[4] == ("coverage: complete, uncovered 0 deg^2 of 237.934 deg^2, grid step "
                        "1.7280 x 1.7280 deg (ew x ns) after 2 iterations")
    assert lines[5] == ("estimated duration: 24.52 s (slews 19.06 s, settle 1.96 s, "
                        "bus 3.51 s, overhead 0.00 s)")
    assert lines[6] == ("bus time: 3.51 s, 14.3 % of the scan (the wire time of each transaction "
                        "at the rig's rates, and each link's latency_s)")
    assert lines[7] == "soft limits: ok"
    rows = lines[9:]
    assert len(rows) == 98
    # the space looks open the pass (east one first: the west one is nearest the first frame)
    assert rows[0].split() == ["0", "0", "space", "-1", "10.5000", "0.0000", "0.0000", "5.2500",
                               "0", "18667", "0.0000"]
    first = rows[2].split()
    assert first[:6] == ["2", "0", "image", "0", "-6.0480", "7.7760"]


def test_full_disk_plan_json(capsys):
    code, out, _ = run(capsys, FULL_DISK, "--json")
    assert code == 0
    d = json.loads(out)
    assert d["frames"] == 98 and d["image_frames"] == 96 and d["space_frames"] == 2
    assert d["left_out"] == 4 and d["left_out_why"] == {"sees only space": 4}
    assert d["coverage"]["complete"] is True and d["coverage"]["iterations"] == 2
    assert d["coverage"]["step_ew_deg"] == pytest.approx(1.728, abs=1e-12)
    assert d["estimated_duration_s"] == pytest.approx(d["slew_s"] + d["settle_s"] + d["bus_s"]
                                                      + d["overhead_s"])
    # each frame's paired read ends 0.5 ms before the encoders' read and the truth reading
    # one after the other would (the ELCOMAT's command sent 1.5 ms into the 2 ms read)
    assert d["estimated_duration_s"] == pytest.approx(24.524, abs=0.001)
    assert d["bus_s"] == pytest.approx(3.558 - 98 * 0.0005, abs=0.001)
    assert d["settle_sd_s"] == 0.0 and d["estimate_note"] is None
    f = d["frame_list"][2]
    assert f["ew_deg"] == pytest.approx(-6.048, abs=1e-9) and f["ns_deg"] == pytest.approx(7.776, abs=1e-9)
    assert f["steps_ns"] == 18500 and f["steps_ew"] == -11542


@pytest.mark.parametrize("name", ["full_disk", "sector", "point", "calibration_grid"])
def test_draw_writes_a_png(capsys, tmp_path, name):
    png = tmp_path / "plan.png"
    code, out, _ = run(capsys, str(ROOT / "scenes" / f"{name}.toml"), "--draw", str(png))
    assert code == 0 and out.startswith(f"scene {name}")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


@pytest.mark.parametrize("body,message", [
    ("[frame]\new_deg = 2.0\nns_deg = 2.0\noverlap = 0.9\n",
     "frame.overlap: must be in [0, 0.5), got 0.9"),
    ("[frame]\new_deg = nan\nns_deg = 2.0\n", "frame.ew_deg: must be a finite number, got nan"),
    ("[frame]\new_deg = 2.0\nns_deg = inf\n", "frame.ns_deg: must be a finite number, got inf"),
    ("[frame]\new_deg = \"2\"\nns_deg = 2.0\n",
     "frame.ew_deg: must be a number, got \"2\" (a string)"),
    ("[frame]\nns_deg = 2.0\n", "frame.ew_deg: required key is missing"),
    ("[frame]\new_deg = 2.0\nns_deg = 2.0\nsize_deg = 2\n",
     "frame.size_deg: unknown key; did you mean 'ns_deg'?"),
    ("[frame]\new_deg = 2.0\nns_deg = 40.0\n", "frame.ns_deg: must be in (0, 21], got 40"),
])
def test_bad_scene_exits_2_with_one_line(capsys, tmp_path, body, message):
    p = tmp_path / "bad.toml"
    p.write_text('[region]\nkind = "box"\new_min_deg = -2\new_max_deg = 2\nns_min_deg = -2\n'
                 'ns_max_deg = 2\n' + body)
    code, out, err = run(capsys, str(p))
    assert code == 2 and out == ""
    assert err == f"bench: {p}:{message}\n"


def test_toml_syntax_error_exits_2(capsys, tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[region\nkind = 1\n")
    code, _, err = run(capsys, str(p))
    assert code == 2
    assert err.startswith(f"bench: {p}:1: TOML syntax error: ") and err.count("\n") == 1


def test_soft_limit_breach_exits_2_naming_the_frame(capsys, tmp_path):
    rig = (ROOT / "rigs" / "sim.toml").read_text().replace(
        "soft_limits_deg = [-15.0, 15.0]   # mechanical angle", "soft_limits_deg = [-5.0, 5.0]")
    p = tmp_path / "tight.toml"
    p.write_text(rig)
    code, out, err = run(capsys, FULL_DISK, "--rig", str(p))
    assert code == 2 and out == ""
    assert err == (f"bench: {p}:axes.ns.soft_limits_deg: frame 2 (target ew -6.0480 deg, ns "
                   f"7.7760 deg) needs the ns axis at beta = 5.2030 deg, beyond its soft limits "
                   f"[-5, 5] deg\n")


def test_bad_rig_exits_2(capsys, tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text((ROOT / "rigs" / "sim.toml").read_text().replace("gear_ratio = 100", "gear_ratio = 0", 1))
    code, _, err = run(capsys, FULL_DISK, "--rig", str(p))
    assert code == 2
    assert err == f"bench: {p}:axes.ns.gear_ratio: must be in (0, 1e+06], got 0\n"


def test_draw_needs_a_png_name(capsys, tmp_path):
    code, _, err = run(capsys, FULL_DISK, "--draw", str(tmp_path / "x.jpg"))
    assert code == 2 and err == f"bench: --draw {tmp_path / 'x.jpg'}: must be a .png file name\n"


def test_plan_works_from_any_directory(tmp_path):
    out = subprocess.run([sys.executable, "-m", "bench.cli", "plan", FULL_DISK], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[2] == "frames: 98 (96 image, 2 space looks) from 100 candidate positions"


def test_draw_into_a_missing_folder_exits_2(capsys, tmp_path):
    png = tmp_path / "no" / "such" / "plan.png"
    code, out, err = run(capsys, FULL_DISK, "--draw", str(png))
    assert code == 2 and out == ""
    assert err == f"bench: --draw {png}: cannot write: No such file or directory\n"


SECTOR = str(ROOT / "scenes" / "sector.toml")


def test_encoder_settle_estimate_prints_its_spread(capsys):
    from bench.scene.config import load_rig, load_scene
    from bench.scene.planner import make_plan

    plan = make_plan(load_scene(SECTOR), load_rig(None))
    assert plan.settle_sd_s > 0.0
    code, out, _ = run(capsys, SECTOR)
    assert code == 0
    line = next(ln for ln in out.splitlines() if ln.startswith("estimated duration: "))
    assert line == (f"estimated duration: {plan.estimated_duration_s:.2f} s (slews "
                    f"{plan.slew_s:.2f} s, settle {plan.settle_s:.2f} s +- "
                    f"{plan.settle_sd_s:.2f} s (1 sd over encoder noise), bus {plan.bus_s:.2f} s, "
                    f"overhead 0.00 s)")
    # the bus time line counts every transaction once: the frames' (bus_s) and the settle
    # samples' before each reading, which the settle time holds
    e = plan.estimate
    assert e.settle_bus_s > 0.0
    bus = e.bus_s + e.settle_bus_s
    nxt = out.splitlines()[out.splitlines().index(line) + 1]
    assert nxt == (f"bus time: {bus:.2f} s, {100 * bus / plan.estimated_duration_s:.1f} % of the "
                   f"scan (the wire time of each transaction at the rig's rates, and each link's "
                   f"latency_s; {e.settle_bus_s:.2f} s of it the settle samples' reads, inside "
                   f"the settle time)")
    assert "note:" not in out


def test_sweep_plan_prints_its_rows_after_the_estimate(capsys, tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text('[mirror]\nmode = "planar"\n[region]\nkind = "box"\new_min_deg = -3\n'
                 'ew_max_deg = 3\nns_min_deg = -2\nns_max_deg = 2\n[frame]\new_deg = 2\n'
                 'ns_deg = 2\n[scan]\npattern = "sweep"\n')
    code, out, _ = run(capsys, str(p))
    assert code == 0
    lines = out.splitlines()
    i = next(i for i, ln in enumerate(lines) if ln.startswith("estimated duration: "))
    assert lines[i + 1].startswith("bus time: ")
    assert lines[i + 2].startswith("sweep: 3 rows at 20.250 deg/s optical (default: 0.9 x the "
                                   "E/W axis's max speed)")
    assert "note:" not in out
    code, out, _ = run(capsys, str(p), "--json")
    assert json.loads(out)["estimate_note"] is None


def test_settle_timeouts_expected_are_said(capsys, tmp_path):
    # 1 count within 4 ms of a ringing mirror: the rule cannot be met, every frame times out
    p = tmp_path / "strict.toml"
    p.write_text('[mirror]\nmode = "planar"\n[region]\nkind = "box"\new_min_deg = -1\n'
                 'ew_max_deg = 1\nns_min_deg = -1\nns_max_deg = 1\n[frame]\new_deg = 1\n'
                 'ns_deg = 1\n[settle]\nkind = "encoder"\ncounts = 1\ntimeout_s = 0.05\n')
    code, out, _ = run(capsys, str(p))
    assert code == 0
    frames = int(out.splitlines()[2].split()[1])
    assert (f"settle: the encoder rule is expected to time out on about {frames} frames "
            f"({p}:settle.timeout_s)") in out.splitlines()


@pytest.mark.parametrize("old, new, key, message", [
    ("gear_ratio = 100", "gear_ratio = 100\nresonance_hz = 0", "axes.ns.resonance_hz",
     "must be in (0, 1e+06], got 0"),
    ("gear_ratio = 100", "gear_ratio = 100\ndamping_ratio = 1.0", "axes.ns.damping_ratio",
     "must be in [0, 1), got 1"),
    ("gear_ratio = 100", "gear_ratio = 100\nhome_approach_steps = 0.5",
     "axes.ns.home_approach_steps", "must be an integer, got 0.5"),
    ("zero_counts = 0", "zero_counts = 0\nnoise_counts = -1", "encoders.ns.noise_counts",
     "must be in [0, 1e+06], got -1"),
    ("seed = 1", "seed = 1\nsettle_estimate_s = -0.1", "settle_estimate_s",
     "must be in [0, 60], got -0.1"),
])
def test_bad_dynamics_key_exits_2(capsys, tmp_path, old, new, key, message):
    p = tmp_path / "rig.toml"
    p.write_text((ROOT / "rigs" / "sim.toml").read_text().replace(old, new, 1))
    code, out, err = run(capsys, FULL_DISK, "--rig", str(p))
    assert code == 2 and out == ""
    assert err == f"bench: {p}:{key}: {message}\n"

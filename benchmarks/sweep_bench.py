"""Sweep benchmark: continuous E/W swaths (fly scans) against step-stare, on each simulated rig.

For the full disk (``scenes/full_disk.toml``), the shipped sector (``scenes/sector.toml``) and
``--random N`` random geodetic sectors of 1° × 1° frames that the repository does not ship
(drawn with a fixed seed, ``--seed``, on the visible disk), each is run twice on the simulated
rig: as the step-stare scene it is, and as a sweep (the same scene with ``pattern = "sweep"``
and the default rate: the same frames, the same settle rule at each row's start). Both scan
times (summary ``scan_time_s``, simulated seconds) are printed with their ratio, the pointing
error of both (RMS and max of the judged source: the truth sensor where the rig has one), and
the sweep's cross-scan, along-scan and smear maxima, and how many frames of each were flagged
(``flagged``: the settle rule failed before the frame; a sweep's first frame of a row after a
flying turnaround is flagged when the N/S encoder was not within the rule's ``counts`` of the
line over its last samples before the row started). The random sectors keep the step-stare
rule (20 counts, 7.5 µrad mechanical) for both: a streamed N/S axis tracks the line at the
rows' start within some 20 to 50 counts, so most of their flying turnarounds flag the row's
first frame; the shipped ``scenes/sector_sweep.toml`` sets 200 counts for that. A flag does
not change the timeline: a flying turnaround's hold is fixed by the plan
(:func:`bench.scene.sweep.flying_hold`), so the times compare the same motion either way.

Target (issue 12): on any sector of 1° × 1° frames, the sweep takes at most 0.6× the
step-stare time, on every simulated rig. The full disk (2° × 2° frames) is printed without a
target. Exit status 0 when every sector meets it, 1 otherwise.

Beside each ratio: ``floor s``, a kinematic lower bound of the sweep's scan time
(:func:`sweep_floor`), and ``best``, that bound over the measured step-stare time: the
ratio no sweep of those rows could beat at the rig's acceleration and the scene's rate. A
sector whose ``best`` is above the target cannot meet it however the turnarounds are run;
the verdict says ``FAIL (floor)`` then. The bound is a bound, not a baseline: no motion is
that fast (it has no settle, no bus time, no cruise margins, no ringing), and it is taken from
the planner's own rows and axis profiles, so a different plan (other rows, another rate)
has another. Its terms, in the run's order (:func:`bench.scene.sweep.schedule`):

* the same initial move as the measured run, from home (steps 0, 0) to the first row's run-up
  start, rest to rest on each axis at its top speed and acceleration (the slower axis);
* for each row, the E/W's ramp to the row's speed ``v/a`` when it is entered standing, and its
  cruise over its windows (the first window's open to the last one's close);
* between two rows, the longer of the E/W's change of velocity ``(v1 + v2)/a`` (a reversal,
  ``2v/a`` at one speed, or a row behind the last one in the same direction; a row ahead in
  the same direction ``|v1 - v2|/a``) and the N/S's step rest to rest between the lines (the
  line's N/S steps where the last window closes, to where the next first window opens; the
  N/S's motion along the lines, a few per cent of its top speed, is left out, as the engine
  steps it from rest);
* a step-stare frame (a space look) between rows: the last row's ramp down ``v/a``, then rest
  to rest from the row's run-down end to the frame and from it to the next run-up start;
* after the last row its ramp down ``v/a``.

    .venv/bin/python benchmarks/sweep_bench.py [--rigs rigs/sim.toml ...] [--random 6] [--seed 1]
"""
from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGET = 0.6
SECTOR = """name = "{name}"
[mirror]
mode = "planar"
[region]
kind = "sector"
sub_lon_deg = 104.7
lat_min_deg = {lat0:.2f}
lat_max_deg = {lat1:.2f}
lon_min_deg = {lon0:.2f}
lon_max_deg = {lon1:.2f}
[frame]
ew_deg = 1.0
ns_deg = 1.0
overlap = 0.1
[settle]
kind = "encoder"
counts = 20
dwell_s = 0.005
timeout_s = 0.5
"""


def random_sectors(n: int, seed: int, folder: Path) -> list[Path]:
    """``n`` sector scenes of 1° frames, 15-45° of latitude and longitude, centred within 45°
    of the sub-satellite point (on the visible disk, away from the limb)."""
    import random

    rng = random.Random(seed)
    out = []
    for i in range(n):
        dlat, dlon = rng.uniform(15, 45), rng.uniform(15, 45)
        lat = rng.uniform(-40 + dlat / 2, 40 - dlat / 2)
        lon = 104.7 + rng.uniform(-40 + dlon / 2, 40 - dlon / 2)
        p = folder / f"random{i}.toml"
        p.write_text(SECTOR.format(name=f"random{i}", lat0=lat - dlat / 2, lat1=lat + dlat / 2,
                                   lon0=lon - dlon / 2, lon1=lon + dlon / 2))
        out.append(p)
    return out


def sweep_floor(scene_path: Path, rig: str) -> float:
    """The kinematic lower bound of the sweep's scan time (s): the module docstring's terms,
    from the planner's rows of the scene swept on ``rig``."""
    from bench.scene import sweep
    from bench.scene.config import load_rig, load_scene
    from bench.scene.motion import move_time
    from bench.scene.planner import make_plan

    cfg = load_rig(rig)
    plan = make_plan(dataclasses.replace(load_scene(scene_path), pattern="sweep"), cfg)
    axes = [cfg.axes["ns"], cfg.axes["ew"]]

    def move(a, b) -> float:            # both axes rest to rest, the slower
        return max(float(move_time(b[i] - a[i], ax.max_speed, ax.accel)) for i, ax in enumerate(axes))

    def at(row, t: float) -> tuple[float, float]:    # (ns, ew) steps on the line at t
        s = 1.0 if row.end_ew >= row.alpha0 else -1.0
        a = row.alpha0 + s * row.speed * t
        return row.beta_at_alpha(a), a

    def opens(row) -> float:
        return min(w[0] for w in row.windows)

    def closes(row) -> float:
        return max(w[1] for w in row.windows)

    def between(p, n) -> float:
        (b1, a1), (b2, a2) = at(p, closes(p)), at(n, opens(n))
        s1 = 1.0 if p.end_ew >= p.alpha0 else -1.0
        s2 = 1.0 if n.end_ew >= n.alpha0 else -1.0
        ahead = s1 == s2 and (a2 - a1) * s1 >= 0.0
        ew = abs(p.speed - n.speed) / n.accel if ahead else (p.speed + n.speed) / n.accel
        return max(ew, float(move_time(b2 - b1, axes[0].max_speed, axes[0].accel)))

    total, pose, last = 0.0, (0.0, 0.0), None
    for kind, item in sweep.schedule(plan, plan.rows):
        if kind == "frame":
            if last is not None:            # down to rest at the run-down end
                total += last.speed / last.accel
                pose = (last.beta_at_alpha(last.end_ew), float(last.end_ew))
            target = (float(item.steps_ns), float(item.steps_ew))
            total += move(pose, target)
            pose, last = target, None
            continue
        row = item
        if last is None:
            total += move(pose, row.start) + row.speed / row.accel
        else:
            total += between(last, row)
        total += closes(row) - opens(row)
        last = row
    if last is not None:
        total += last.speed / last.accel
    return total


def run_pair(scene_path: Path, rig: str, out: Path) -> dict:
    from bench.run.session import run_scene
    from bench.scene.config import load_scene

    scene = load_scene(scene_path)
    step = run_scene(scene_path, rig_path=rig, out_dir=out / "step", scene=scene)
    swept = dataclasses.replace(scene, pattern="sweep")
    fly = run_scene(scene_path, rig_path=rig, out_dir=out / "sweep", scene=swept,
                    label="pattern=sweep")
    for r in (step, fly):
        if r.status != "completed":
            raise SystemExit(f"{scene_path.name} on {rig}: run {r.status}: {r.reason}")
    return {"frames": len(scene_frames(step)), "step": step.summary, "sweep": fly.summary}


def scene_frames(res) -> range:
    return range(res.summary.get("frames", 0))


def _num(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def fmt_err(s: dict) -> str:
    p = s.get("pointing_urad") or {}
    return f"{_num(p.get('rms'), '6.1f')}/{_num(p.get('max'), '6.1f')}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rigs", nargs="+", default=[str(ROOT / "rigs" / f"{r}.toml")
                                                  for r in ("sim", "sim-serial", "sim-can")])
    ap.add_argument("--random", type=int, default=6, help="random sectors (default 6)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}, Python "
          f"{platform.python_version()}, {platform.system()} {platform.release()}")
    print("scan times are simulated seconds (summary scan_time_s); floor: the sweep's kinematic "
          "lower bound, best: floor / step-stare; errors RMS/max µrad of the judged source; "
          "sweep: cross/along/smear max µrad; flagged: frames whose settle rule failed, "
          "step-stare/sweep")
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        cases = [("full disk (2° frames)", ROOT / "scenes" / "full_disk.toml", False),
                 ("sector.toml", ROOT / "scenes" / "sector.toml", True)]
        cases += [(p.stem, p, True) for p in random_sectors(args.random, args.seed, folder)]
        for rig in args.rigs:
            name = Path(rig).stem
            print(f"\nrig {name}:")
            print(f"  {'scene':<22} {'frames':>6} {'step-stare s':>12} {'sweep s':>8} {'ratio':>6}"
                  f" {'floor s':>8} {'best':>6}  {'step err':>13}  {'sweep err':>13}"
                  f"  {'cross/along/smear':>19} {'flagged':>7}")
            for label, path, judged in cases:
                r = run_pair(path, rig, folder / name / path.stem)
                t0, t1 = r["step"]["scan_time_s"], r["sweep"]["scan_time_s"]
                ratio = t1 / t0
                floor = sweep_floor(path, rig)
                sw = r["sweep"]
                fig = "/".join(_num((sw.get(k) or {}).get("max"), ".0f")
                               for k in ("cross_scan_urad", "along_scan_urad", "smear_urad"))
                verdict = ""
                if judged:
                    verdict = "PASS" if ratio <= TARGET else "FAIL"
                    if floor / t0 > TARGET:
                        verdict += " (floor)"
                    ok &= ratio <= TARGET
                flags = f"{r['step'].get('settle_flagged', 0)}/{sw.get('settle_flagged', 0)}"
                print(f"  {label:<22} {r['frames']:>6} {t0:>12.2f} {t1:>8.2f} {ratio:>6.3f}"
                      f" {floor:>8.2f} {floor / t0:>6.3f}  {fmt_err(r['step']):>13}"
                      f"  {fmt_err(sw):>13}  {fig:>19} {flags:>7} {verdict}")
    print(f"\nsweep within {TARGET}x of step-stare on every 1° x 1° sector and rig: "
          f"{'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

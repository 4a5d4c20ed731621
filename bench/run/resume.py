"""Resuming a run, and refusing what must not run: a resume on another scene, another rig,
a completed run, a run live in another process, a changed plan; a scan into a folder whose
run is live elsewhere."""
from __future__ import annotations

from pathlib import Path

from bench.errors import InputError
from bench.store.runlog import RunBusy, RunLog, RunLogError, content_hash


def busy_folder(exc: RunBusy, folder: Path) -> InputError:
    """A scan into a folder where another live process runs a run: refused, naming both."""
    return InputError(f"run {exc.run_id} is running in process {exc.pid} on this machine, and "
                      f"this folder's STOP, PAUSE and 'last' are that run's: give this scan "
                      f"another --out, or stop that run first (touch {folder / 'STOP'})",
                      str(folder))


def refuse_another_rig(run_id: int, row: dict, cfg, rig_text: str) -> None:
    """A run's frames are judged together: they must all come from one rig. "Another
    rig" is another parsed rig (:func:`bench.scene.config.rig_hash`): comments, layout and
    the file's path do not count; a rig text that cannot be parsed back is compared as text."""
    from bench.scene.config import logged_rig, rig_hash  # the rig's parsed identity

    try:
        same = rig_hash(logged_rig(row["rig_text"], f"run {run_id}")) == rig_hash(cfg)
    except InputError:
        same = row["rig_text"] == rig_text
    if not same:
        raise InputError(f"run {run_id} ran on another rig ({row['rig_path']}) than this "
                         f"one ({cfg.path}): its frames and these would be judged "
                         f"together; resume it with the rig it started on", "--resume")


def open_resumed(log: RunLog, run_id: int, planned: int, *, plan, scene_text: str, cfg,
                 rig_text: str) -> tuple[set, str]:
    """Refuse a resume that must not be (no such run, another scene or rig, completed, live
    elsewhere, a changed plan), then claim the run for this process. Returns the keys of the
    frames it logged and the text of its "resumed" event."""
    try:
        row = log.run(run_id)
    except RunLogError:
        raise InputError(f"no run {run_id} in {log.path}", "--resume") from None
    if row["scene_hash"] != content_hash(scene_text):
        raise InputError(f"run {run_id} was made with a different scene "
                         f"({row['scene_path']}, content changed); cannot resume it", "--resume")
    if row["status"] == "completed":
        raise InputError(f"run {run_id} is already completed; nothing to resume", "--resume")
    refuse_another_rig(run_id, row, cfg, rig_text)
    owner = log.live_owner(run_id) if row["status"] == "running" else None
    if owner is not None:  # two processes must never drive one bench through one run
        raise InputError(f"run {run_id} is still running in process {owner} on this machine; "
                         f"stop it first (touch {Path(log.path).parent / 'STOP'}) or let it end",
                         "--resume")
    done = log.done_keys(run_id)
    # the same scene text must still plan the same frames (a changed planner or rig
    # would make "skip the logged frames" skip the wrong ones)
    planned_at = {(f.repeat, f.index): (f.ew, f.ns) for f in plan.frames}
    for f in log.frames(run_id, ["repeat", "idx", "target_ew", "target_ns"]):
        want = planned_at.get((f["repeat"], f["idx"]))
        if want is None or abs(want[0] - f["target_ew"]) > 1e-12 or abs(want[1] - f["target_ns"]) > 1e-12:
            raise InputError(f"run {run_id} logged frame {f['idx']} (repeat {f['repeat']}) at a target "
                             f"today's plan does not have; the plan changed, cannot resume", "--resume")
    try:  # the liveness check and the claim in one transaction (two resumes at once)
        log.claim(run_id, status="running")
    except RunBusy as exc:
        raise (InputError(str(exc), "--resume") if exc.run_id == run_id
               else busy_folder(exc, Path(log.path).parent)) from None
    # logged by the engine, where a log that cannot take it aborts the claimed run
    note = (f"{len(done)} of {planned} frames already logged; previous status "
            f"{row['status']}" + (f" ({row['reason']})" if row["reason"] else ""))
    return done, note

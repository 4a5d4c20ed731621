"""``bench scan SCENE [--rig FILE] [--out DIR] [--resume RUN] [--calibration FILE]
[--force-calibration] [--paused]``: run a scene and judge it.

Prints the run id when the run starts and a one-line summary at the end; the progress bar
goes to stderr. Exit codes: 0 the scene's criteria hold, 1 they fail, 2 bad input,
3 device fault (or lost steps), 4 storage fault (the run log's disk full, an I/O error,
read-only: axes stopped, run marked aborted where the log still allows; ``--resume`` finishes
it), 130 stopped (Ctrl-C, SIGTERM or ``<out>/STOP``).
Pause with ``touch <out>/PAUSE`` (the run waits after the frame in flight), resume by
removing it; ``--paused`` starts that way (homed, before the first frame). A STOP or PAUSE
file already in ``<out>`` when the scan starts is refused with exit 2 (it is not this run's:
remove it). A calibration (``--calibration`` or the scene's ``[mirror] calibration``)
fitted on another rig, or recording none, is refused with exit 2 naming the difference;
``--force-calibration`` scans with it anyway and logs a ``calibration_forced`` event.
"""
from __future__ import annotations

import sys

from bench.cli.args import run_id


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "scan", help="run a scene on a rig and judge it against the scene's criteria",
        description="Run a scene on a rig (the simulated one by default), log every frame to "
                    "<out>/runlog.sqlite and judge the run. Pause: touch <out>/PAUSE; stop: "
                    "touch <out>/STOP or Ctrl-C.")
    p.add_argument("scene", metavar="SCENE", help="scene TOML file")
    p.add_argument("--rig", metavar="FILE", default=None,
                   help="rig TOML file (default: the built-in simulated rig)")
    p.add_argument("--out", metavar="DIR", default="runs",
                   help="output folder: run log and control files (default: ./runs)")
    p.add_argument("--resume", metavar="RUN", type=run_id, default=None,
                   help="carry on run RUN of the log in --out, skipping frames it logged")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="scan with the gimbal of this `bench calibrate` file instead of the "
                        "scene's [mirror]")
    p.add_argument("--force-calibration", action="store_true",
                   help="scan with a calibration fitted on another rig (or recording none) "
                        "instead of refusing it; the run log records the override")
    p.add_argument("--paused", action="store_true",
                   help="start paused: open the rig, home, then wait before the first frame "
                        "until <out>/PAUSE (which this creates) is removed")
    p.set_defaults(func=handle)


def _say(text: str) -> None:
    print(text, flush=True)


def handle(args) -> int:
    from bench.cli.exits import exit_code
    from bench.run.session import run_scene

    result = run_scene(args.scene, rig_path=args.rig, out_dir=args.out, resume=args.resume,
                       progress=sys.stderr, announce=_say, calibration=args.calibration,
                       force_calibration=args.force_calibration, start_paused=args.paused)
    try:
        _say(result.line())
    except BrokenPipeError:
        raise  # the reader left: exit 141, as documented
    except (OSError, ValueError):  # stdout on a full disk: the log holds the result, and the
        pass                       # exit code says it (was: a traceback, exit 1)
    return exit_code(result)

"""``bench report RUN [--log DB] [--out DIR] [--plots LIST]``: summary, CSV, plots, HTML."""
from __future__ import annotations

from pathlib import Path

from bench.cli.args import run_id


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report", help="write a run's report: summary.json, frames.csv, PNG plots, index.html")
    p.add_argument("run", metavar="RUN", type=run_id, help="run id (printed by bench scan)")
    p.add_argument("--log", metavar="DB", default="runs/runlog.sqlite",
                   help="run log (default: runs/runlog.sqlite)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="report folder (default: <log folder>/report-<RUN>)")
    p.add_argument("--plots", metavar="LIST", default=None,
                   help="comma-separated plots to draw: quiver,time,histogram,trace,sweep "
                        "(default: all; 'none' for none)")
    p.set_defaults(func=handle)


def handle(args) -> int:
    from bench.errors import InputError
    from bench.report import parse_plots, write_report
    from bench.store.runlog import RunLog

    plots = parse_plots(args.plots)
    log_path = Path(args.log)
    if not log_path.is_file():
        raise InputError("no such run log", str(log_path))
    out = Path(args.out) if args.out else log_path.parent / f"report-{args.run}"
    with RunLog(log_path, readonly=True) as log:  # a report never writes to the log
        doc = write_report(log, args.run, out, plots=plots)
    v, fv = doc["verdict"], doc["frame_verdicts"]
    failing = ""
    if fv["failing"]:  # which frames failed: the first ids, all of them in frames.csv
        more = ", ..." if fv["failing"] > len(fv["failing_ids"]) else ""
        failing = (f"; {fv['failing']} of {fv['frames']} frames fail "
                   f"(repeat/index: {', '.join(fv['failing_ids'])}{more})")
    print(f"run {args.run} ({doc['run']['status']}): {'PASS' if v['passed'] else 'FAIL'}{failing}; "
          f"report in {out / 'index.html'}")
    return 0

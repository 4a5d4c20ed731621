"""The report's index.html: the run's header, criteria, per-frame verdicts, statistics, plots
and events on one page."""
from __future__ import annotations

import html
from pathlib import Path

from bench.analysis.compare import ENCODER_CURVE_NOTE
from bench.analysis.verdict import FAIL, FRAME_CRITERIA, NA, PASS, FrameVerdict
from bench.report.data import DEG as _DEG, ReportData
from bench.report.files import FORMAT

MAX_HTML_EVENTS = 500  # events listed in index.html
MAX_HTML_FRAMES = 1000  # frame-verdict rows in index.html (every frame is in frames.csv)


def _fmt(v, unit="") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}{unit}"
    return f"{v}{unit}"


def _stat_rows(s: dict) -> list[tuple[str, str, dict]]:
    """(row name, unit, statistics) for the statistics table: readable names, each once."""
    src = s["source"]
    judged = "truth sensor vs target" if src == "truth" else "encoders vs target (through the model)"
    rows: list[tuple[str, str, dict | None]] = [
        (f"Pointing error, {judged} (judged)", "µrad", s.get("pointing_urad")),
        ("\u2003E/W component", "µrad", s.get("pointing_ew_urad")),
        ("\u2003N/S component", "µrad", s.get("pointing_ns_urad"))]
    if src == "truth":  # else the encoders' row is the judged row above
        rows.append(("Pointing error, encoders vs target (through the model)", "µrad",
                     s.get("encoder_urad")))
    rows.append(("Image-rotation error", "µrad", s.get("rotation_urad")))
    if "ground_km" in s:
        rows.append((f"Ground distance at the Earth point ({src})", "km", s["ground_km"]))
    return [(name, unit, st) for name, unit, st in rows if st is not None]


def _bus_html(doc: dict, out) -> str:
    """The bus section: each link's transactions, bytes and wire seconds, and the trace files
    (linked relative to the report's folder ``out``)."""
    e = html.escape
    bus, traces = doc.get("bus"), doc.get("traces") or []
    if bus is None:
        body = "<p>no bus counts in the log (a run logged before schema 2, or cut short)</p>"
    else:
        rows = "".join(
            f"<tr><th scope=row>{e(name)}</th>" + "".join(
                f"<td class=num>{e(_fmt(c[k]))}</td>" for k in ("transactions", "bytes_sent", "bytes_received"))
            + f"<td class=num>{c['wire_s']:.4f}</td></tr>" for name, c in bus["links"].items())
        body = ('<table id="bus"><tr><th>link</th><th>transactions</th><th>bytes sent</th>'
                f'<th>bytes received</th><th>wire time (s)</th></tr>{rows}'
                f'<tr><th scope=row>all links</th><td class=num>{bus["transactions"]}</td><td></td>'
                f'<td></td><td class=num>{bus["wire_s"]:.4f}</td></tr></table>'
                "<p><small>A transaction is one request and its replies (on CAN an SDO exchange, "
                "or a SYNC and the PDOs it triggers), retries included; wire time is the frames' "
                "time on the bus (timebase/wire.py) plus each link's latency_s per transaction. "
                "A resumed run's parts are added.</small></p>")
    if traces:
        import os

        def href(p):
            return os.path.relpath(p, out) if out is not None else Path(p).resolve().as_uri()

        body += '<ul id="traces">' + "".join(
            f'<li>{e(t["link"])}: <a href="{e(href(t["path"]))}">{e(t["path"])}</a></li>'
            for t in traces) + "</ul>"
    return "<h2>Bus</h2>" + body


SWEEP_ROWS = (("cross_scan_urad", "Cross-scan error (largest in each window; judged by max_cross_scan_urad)"),
              ("along_scan_urad", "Along-scan error (at each window's opening; max_along_scan_urad)"),
              ("smear_urad", "Smear (peak-to-peak within each window; max_smear_urad)"))


def _sweep_html(doc: dict) -> str:
    """The Sweep section of a continuous sweep's page: its rate, sample rate and window, and
    the statistics of the frames' window figures ('' for a run that swept nothing)."""
    e = html.escape
    info, s = doc.get("sweep"), doc["summary"]
    if info is None:
        return ""
    win = info["window_s"]
    win_txt = "n/a" if win is None else f"{win * 1e3:.4g} ms" + (
        " (frame.integration_s)" if info["window_fixed"] else " (one frame width's crossing time)")
    rows = "".join(
        f"<tr><th scope=row>{e(label)}</th><td>µrad</td>" + "".join(
            f"<td>{e(_fmt((s.get(key) or {}).get(k)))}</td>" for k in ("n", "max", "rms", "p9973"))
        + "</tr>" for key, label in SWEEP_ROWS)
    src = "truth sensor" if s.get("sweep_source", s.get("source")) == "truth" else "encoders"
    return (f'<h2>Sweep</h2><table id="sweep-settings">'
            f"<tr><th scope=row>Scan rate</th><td>{info['rate_deg_s']:.4g} optical deg/s</td></tr>"
            f"<tr><th scope=row>Sample rate</th><td>{e(_fmt(info['sample_hz'], ' Hz'))}</td></tr>"
            f"<tr><th scope=row>Frame window</th><td>{e(win_txt)}</td></tr>"
            f"<tr><th scope=row>Rows swept</th><td>{info['rows']}</td></tr></table>"
            '<table id="sweep-statistics"><tr><th></th><th>unit</th><th>n</th><th>max</th>'
            f"<th>RMS</th><th>99.73 %</th></tr>{rows}</table>"
            f"<p><small>Window figures of the {e(src)} (the judged source) against the ideal "
            "constant-rate line, over the logged frames; per sample along each row in the sweep "
            "plot below.</small></p>")


def page_html(doc: dict, data: ReportData, drawn: dict, captions: dict, out=None) -> str:
    """index.html for the summary ``doc`` of ``data``, with the plots ``drawn`` and their
    captions; ``out``: the report's folder (trace files are linked relative to it)."""
    e = html.escape
    run, s, v = doc["run"], doc["summary"], doc["verdict"]
    scene = data.scene
    stats = "".join(
        f"<tr><th scope=row>{e(name)}</th><td>{e(unit)}</td>" + "".join(
            f"<td>{e(_fmt(st.get(k)))}</td>" for k in ("n", "max", "rms", "p9973")) + "</tr>"
        for name, unit, st in _stat_rows(s))
    ft, sl = s.get("frame_time_s") or {}, s.get("slew_s") or {}
    times = "".join(
        f"<tr><th scope=row>{e(name)}</th><td>{e(_fmt(st.get('n')))}</td>"
        f"<td>{e(_fmt(st.get('max')))}</td><td>{e(_fmt(st.get('mean')))}</td></tr>"
        for name, st in (("Time per frame step (judged by max_frame_time_s)", ft),
                         ("Approach slews (first frame, space looks, after a resume)", sl)))
    checks = "".join(f"<li class={'ok' if c['passed'] else 'bad'}>{e(c['text'])}</li>"
                     for c in v["checks"]) or "<li>no criteria in the scene</li>"
    reasons = "".join(f"<li>{e(r)}</li>" for r in v["reasons"])
    ev = "".join(f"<tr><td>{e(_fmt(x['t']))}</td><td>{e(x['kind'])}</td><td>{e(x['message'])}</td></tr>"
                 for x in data.events[:MAX_HTML_EVENTS])
    if len(data.events) > MAX_HTML_EVENTS:  # the page stays readable; the log keeps every one
        ev += (f"<tr><td></td><td></td><td>... and {len(data.events) - MAX_HTML_EVENTS} more events "
               f"in the run log (counts by kind in summary.json)</td></tr>")
    imgs = "".join(f'<figure id="plot-{e(k)}"><img src="{e(f)}" alt="{e(k)} plot">'
                   f"<figcaption>{e(captions.get(k, ''))}</figcaption></figure>"
                   for k, f in drawn.items())
    verdict = "PASS" if v["passed"] else "FAIL"
    name = scene.name if scene is not None else Path(str(run["scene_path"])).stem
    desc = scene.description if scene is not None else ""
    rig = data.rig
    rig_txt = f"<b>{e(data.rig_name())}</b>" + (f" <code>{e(str(run['rig_path']))}</code>"
                                                if run["rig_path"] else "")
    if rig is not None:
        rig_txt += (f" (simulated, seed {rig.seed}" if rig.simulated else " (real devices") + (
            f"; truth sensor {e(rig.truth.driver)})" if rig.truth is not None else "; no truth sensor)")
    truth = {"truth": "truth sensor vs target", "encoder": "encoders vs target (no truth-sensor data)"}
    stop = run["stop_utc"] or "not stopped (still running, or killed)"
    header = "".join(f"<tr><th scope=row>{k}</th><td>{val}</td></tr>" for k, val in (
        ("Scene", f"<b>{e(name)}</b> &mdash; {e(desc) if desc else '<i>no description</i>'}"),
        ("Scene file", f"<code>{e(str(run['scene_path']))}</code> (sha256 {e(run['scene_hash'][:12])}&hellip;)"),
        ("Rig", rig_txt),
        ("Mirror", e(data.mirror_text())),
        ("Judged on", e(truth.get(s["source"], s["source"]))),
        ("Start (UTC)", e(run["start_utc"] or "n/a")),
        ("Stop (UTC)", e(stop)),
        ("Status", f"<b>{e(run['status'])}</b>" + (f" &mdash; {e(run['reason'])}" if run["reason"] else "")),
        ("Frames", f"{s['frames']} of {run['planned_frames']} logged"
                   + ("; resumed before frame " + ", ".join(
                       data.frame_verdicts.frames[i].id if i < len(data.frames) else "(none after)"
                       for i in data.resumes) if data.resumes else "")),
        ("Software", e(", ".join(f"{k} {x}" for k, x in sorted(run["versions"].items())))),
    ))
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Run {run['id']} {e(name)}: {verdict}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:75em}}td,th{{padding:2px 8px;border-bottom:1px solid #ddd;text-align:left}}
.ok{{color:#070}}.bad{{color:#a00}}.na{{color:#777}}tr.bad td{{background:#fee}}img{{max-width:100%}}figure{{margin:1em 0}}
figcaption{{max-width:60em}}td.num{{text-align:right}}</style></head><body>
<h1>Run {run['id']} &mdash; {e(name)} &mdash; <span class="{'ok' if v['passed'] else 'bad'}">{verdict}</span></h1>
<table id="header">{header}</table>
<h2>Criteria</h2><ul id="criteria">{checks}</ul>{('<h3>Reasons</h3><ul>' + reasons + '</ul>') if reasons else ''}
{_frames_html(data)}
<h2>Statistics</h2>
<table id="statistics"><tr><th></th><th>unit</th><th>n</th><th>max</th><th>RMS</th><th>99.73 %</th></tr>
{stats}</table>
<p><small>Statistics are of |error| over the logged frames; n/a: not computed (no criterion asks
for it) or no data.</small></p>
<p id="encoder-note">{e(ENCODER_CURVE_NOTE)}</p>
<table id="times"><tr><th>times (s, rig clock)</th><th>n</th><th>max</th><th>mean</th></tr>{times}</table>
<p>Scan time {e(_fmt(s.get('scan_time_s'), ' s'))} (sum of frame times); frames flagged by the settle rule: {s['settle_flagged']}.
Files: <a href="summary.json">summary.json</a>, <a href="frames.csv">frames.csv</a> (format {FORMAT}).</p>
{_sweep_html(doc)}
{_bus_html(doc, out)}
<h2>Plots</h2>{imgs or '<p>none asked for</p>'}
<h2>Events</h2><table id="events"><tr><th>t (s)</th><th>kind</th><th>message</th></tr>{ev}</table>
</body></html>
"""


def _check_cell(fv: FrameVerdict, name: str) -> str:
    """The table cell of a frame's check on one of the per-frame criteria the scene sets."""
    c = fv.check(name)
    assert c is not None  # judge_frames gives every frame a check on each criterion set
    return f'<td class="{ {PASS: "ok", FAIL: "bad"}.get(c.result, "na") }">{html.escape(c.result)}</td>'


def _frames_html(data: ReportData) -> str:
    """The per-frame verdict section: counts per criterion and a table of the frames."""
    e = html.escape
    fvs = data.frame_verdicts
    limits = fvs.limits
    out = ['<h2>Frame verdicts</h2>']
    if data.scene is None:
        out.append("<p>The logged scene no longer loads: its per-frame criteria are unknown and "
                   "no frame is judged (every frame is listed without a verdict).</p>")
    elif not limits:
        out.append("<p>The scene sets no per-frame criterion (max_urad, max_rotation_urad, "
                   "max_frame_time_s); every frame is listed without a verdict.</p>")
    failing = fvs.failing
    out.append(f'<p id="frame-summary" class="{"bad" if failing else "ok"}">{e(fvs.line(first=20))}.</p>')
    if limits:
        out.append("<ul>" + "".join(
            f"<li>{e(n)} &le; {lim:g} {e(FRAME_CRITERIA[n][1])} ({e(FRAME_CRITERIA[n][0])}): "
            f"{c[PASS]} pass, {c[FAIL]} fail, {c[NA]} n/a</li>"
            for n, lim in limits.items() for c in (fvs.counts(n),)) + "</ul>")
    out.append("<p><small>Each frame is judged on the "
               f"{'truth-sensor' if fvs.source == 'truth' else 'encoder'} pointing error (as the run "
               "is); the time per frame (move + settle + read) only on frame steps: an approach slew "
               "(the first frame, to or from a space look, after a resume) is n/a for "
               "max_frame_time_s and reported apart. RMS and 99.73 % are judged on the whole run."
               "</small></p>")
    rows = list(zip(data.frames, fvs.frames))
    note = ""
    if len(rows) > MAX_HTML_FRAMES:
        rows = [r for r in rows if not r[1].passed][:MAX_HTML_FRAMES]
        note = (f"<p>{len(data.frames)} frames: only the failing ones are listed "
                f"(at most {MAX_HTML_FRAMES}); every frame is in frames.csv.</p>")
    heads = "".join(f"<th>{e(n)}</th>" for n in limits)
    body = []
    for f, fv in rows:
        ew = _fmt(None if f.get("target_ew") is None else f["target_ew"] * _DEG)
        ns = _fmt(None if f.get("target_ns") is None else f["target_ns"] * _DEG)
        cells = "".join(_check_cell(fv, n) for n in limits)
        why = "; ".join(fv.failures())
        body.append(
            f'<tr class="{"bad" if not fv.passed else ""}" id="frame-{e(fv.id)}"><td>{e(fv.id)}</td>'
            f"<td>{e(fv.kind)}</td><td class=num>{e(ew)}</td><td class=num>{e(ns)}</td>"
            f"<td class=num>{e(_fmt(fv.error_urad))}</td><td class=num>{e(_fmt(fv.rotation_urad))}</td>"
            f"<td class=num>{e(_fmt(fv.time_s))}</td><td>{'step' if fv.step else 'slew'}</td>"
            f"{cells}<td>{e(fv.result)}</td><td>{e(why)}</td></tr>")
    src = "truth" if fvs.source == "truth" else "encoder"
    out.append(note + '<table id="frame-verdicts"><tr><th>frame (repeat/index)</th><th>kind</th>'
               "<th>target E/W (deg)</th><th>target N/S (deg)</th>"
               f"<th>{src} error (µrad)</th><th>rotation error (µrad)</th><th>time (s)</th>"
               f"<th>step/slew</th>{heads}<th>verdict</th><th>why</th></tr>" + "".join(body) + "</table>")
    return "\n".join(out)

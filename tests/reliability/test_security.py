"""Security: the fakes listen on 127.0.0.1 only; scene and rig files are data (no eval, exec,
pickle, marshal or import by name beyond the driver registry and the CLI's fixed command
table); a rig naming an unknown driver is refused by name; paths from a scene cannot write
outside the output folder."""
from __future__ import annotations

import ast
import json
import os
import re
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from bench.cli import main
from bench.scene.config import load_rig

ROOT = Path(__file__).resolve().parents[2]
RIGS = ROOT / "rigs"
LOOPBACK = "127.0.0.1"


# --------------------------------------------------------------------------- listening sockets

def _ip4(hexaddr: str) -> str:
    return socket.inet_ntoa(struct.pack("<I", int(hexaddr, 16)))


def _ip6(hexaddr: str) -> str:
    raw = b"".join(struct.pack("<I", int(hexaddr[i:i + 8], 16)) for i in range(0, 32, 8))
    if raw[:12] == b"\0" * 10 + b"\xff\xff":  # v4-mapped: the IPv4 address it stands for
        return socket.inet_ntoa(raw[12:])
    return socket.inet_ntop(socket.AF_INET6, raw)


def inet_sockets(pid: int | str = "self") -> list[dict]:
    """Every TCP/UDP socket (v4 and v6) of process ``pid``: proto, state, local and remote
    address, matched from /proc/<pid>/net/* by the inodes of /proc/<pid>/fd."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    out, seen = [], set()
    for proto in ("tcp", "tcp6", "udp", "udp6", "raw", "raw6"):
        path = f"/proc/{pid}/net/{proto}"
        if not os.path.exists(path):
            continue
        ip = _ip6 if proto.endswith("6") else _ip4
        with open(path) as fh:
            next(fh)
            for line in fh:
                f = line.split()
                inode = int(f[9])
                if inode not in inodes:
                    continue
                (la, lp), (ra, rp) = f[1].split(":"), f[2].split(":")
                out.append({"proto": proto, "state": f[3], "local": ip(la), "lport": int(lp, 16),
                            "remote": ip(ra), "inode": inode})
                seen.add(inode)
    unix = set()
    with open(f"/proc/{pid}/net/unix") as fh:
        next(fh)
        unix = {int(line.split()[6]) for line in fh if len(line.split()) > 6}
    other = inodes - seen - unix
    assert not other, f"sockets that are neither TCP/UDP nor Unix (raw, packet, netlink?): {other}"
    return out


def _assert_loopback_only(socks: list[dict], new_inodes=None):
    for s in socks:
        if new_inodes is not None and s["inode"] not in new_inodes:
            continue
        assert not s["proto"].startswith("raw"), s
        assert s["local"] == LOOPBACK, f"bound to {s['local']}: {s}"
        if s["state"] == "01":  # established: the peer is on loopback too
            assert s["remote"] == LOOPBACK, s


def _listening(socks, new_inodes):
    return [s for s in socks if s["inode"] in new_inodes and s["proto"].startswith("tcp")
            and s["state"] == "0A"]


@pytest.mark.parametrize("rig_file, bus, min_listening", [
    ("sim.toml", None, 1), ("sim.toml", "rtu", 0), ("sim-serial.toml", None, 0),
    ("sim-can.toml", None, 0)])
def test_a_started_simulated_bench_binds_loopback_only(rig_file, bus, min_listening):
    from dataclasses import replace

    from fakes.sim import SimulatedBench

    rig = load_rig(RIGS / rig_file)
    if bus:
        rig = replace(rig, bus=bus)
    before = {s["inode"] for s in inet_sockets()}
    sim = SimulatedBench.from_rig(rig)
    try:
        endpoints = sim.start()
        socks = inet_sockets()
        new = {s["inode"] for s in socks} - before
        _assert_loopback_only(socks, new)
        listening = _listening(socks, new)
        assert len(listening) >= min_listening, socks
        # every TCP endpoint the bench announces is one of those loopback listeners
        tcp_eps = [ep for ep in endpoints if str(ep["address"]).startswith("tcp://")]
        ports = {s["lport"] for s in listening}
        for ep in tcp_eps:
            host, port = ep["address"][6:].rsplit(":", 1)
            assert host == LOOPBACK and int(port) in ports, ep
        if rig_file == "sim.toml" and not bus:
            assert len(tcp_eps) >= 4  # 2 drives + 2 encoders over Modbus TCP
    finally:
        sim.close()


@pytest.mark.slow
@pytest.mark.parametrize("rig_file", ["sim.toml", "sim-can.toml"])
def test_bench_sim_serve_listens_on_loopback_only(rig_file):
    """The separate ``bench sim serve`` process, inspected from outside through /proc."""
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "sim", "serve", "--rig",
                             str(RIGS / rig_file)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        ready = []
        t = threading.Thread(target=lambda: ready.append(proc.stderr.readline()))
        t.start()
        t.join(30)
        assert ready and ready[0].startswith("bench sim serve: ready, "), ready
        n = int(ready[0].split("ready, ")[1].split()[0])
        endpoints = [proc.stdout.readline() for _ in range(n)]
        socks = inet_sockets(proc.pid)
        _assert_loopback_only(socks)
        tcp_eps = [json.loads(e)["address"] for e in endpoints if '"tcp://' in e]
        ports = {s["lport"] for s in _listening(socks, {s["inode"] for s in socks})}
        assert all(a.startswith("tcp://127.0.0.1:") and int(a.rsplit(":", 1)[1]) in ports
                   for a in tcp_eps), (tcp_eps, socks)
        if rig_file == "sim.toml":
            assert len(tcp_eps) >= 4
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
    assert proc.returncode == 0


# --------------------------------------------------------------------------- files are data

ALLOWED_DYNAMIC_IMPORT = {"drivers/registry.py", "bench/cli/__init__.py"}
FORBIDDEN_CALLS = {"eval", "exec", "compile", "__import__"}
FORBIDDEN_MODULES = {"pickle", "cPickle", "marshal", "shelve", "dill", "cloudpickle", "runpy"}


def _sources():
    for pkg in ("bench", "drivers", "fakes"):
        for p in sorted((ROOT / pkg).rglob("*.py")):
            yield p.relative_to(ROOT).as_posix(), p.read_text(encoding="utf-8")


def _findings(rel: str, text: str) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(text, rel)):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if name in FORBIDDEN_CALLS and not (isinstance(f, ast.Attribute) and name == "compile"):
                out.append(f"{rel}:{node.lineno}: {name}()")
            if name == "import_module" and rel not in ALLOWED_DYNAMIC_IMPORT:
                out.append(f"{rel}:{node.lineno}: import_module()")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in FORBIDDEN_MODULES:
                    out.append(f"{rel}:{node.lineno}: import {a.name}")
                if a.name == "importlib" and rel not in ALLOWED_DYNAMIC_IMPORT:
                    out.append(f"{rel}:{node.lineno}: import importlib")
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module.split(".")[0] in FORBIDDEN_MODULES:
                out.append(f"{rel}:{node.lineno}: from {node.module} import")
            if node.module == "importlib" and rel not in ALLOWED_DYNAMIC_IMPORT:
                out.append(f"{rel}:{node.lineno}: from importlib import")
    return out


def test_no_eval_exec_pickle_or_import_by_name_in_the_product():
    sources = list(_sources())
    assert len(sources) > 30
    found = [f for rel, text in sources for f in _findings(rel, text)]
    assert found == []
    # the grep view too (docstrings and comments aside, nothing spells them in code)
    import io
    import tokenize

    words = ("eval(", "exec(", "pickle", "marshal", "__import__")
    for rel, text in sources:
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.NAME and tok.string + "(" in words[:2]:
                nxt = text.splitlines()[tok.start[0] - 1][tok.end[1]:tok.end[1] + 1]
                assert nxt != "(", f"{rel}:{tok.start[0]}: {tok.string}("
            if tok.type == tokenize.NAME:
                assert tok.string not in ("pickle", "marshal", "__import__"), \
                    f"{rel}:{tok.start[0]}: {tok.string}"


def test_the_checker_finds_what_it_looks_for():
    bad = ("import pickle\nfrom marshal import loads\nimport importlib\n"
           "x = eval('1')\nexec('y=1')\n__import__('os')\nimportlib.import_module('os')\n")
    found = _findings("fakes/evil.py", bad)
    assert [f.split(": ", 1)[1] for f in found] == [
        "import pickle", "from marshal import", "import importlib", "eval()", "exec()",
        "__import__()", "import_module()"]
    assert _findings("drivers/registry.py", "import importlib\nimportlib.import_module('x')\n") == []


def test_the_registry_and_the_command_table_are_fixed_tables():
    from bench import cli
    from drivers import registry

    assert all(m.startswith("drivers.") for m, _, _ in registry.DRIVERS.values())
    assert {"model", "plan", "scan", "report", "sweep", "sim", "calibrate", "schema"} <= set(
        cli.COMMAND_MODULES)
    assert all(re.fullmatch(r"[a-z_]+", n) and (ROOT / "bench" / "cli" / f"{n}.py").is_file()
               for n in cli.COMMAND_MODULES)
    # the CLI imports only "bench.cli.<name from its own list>"
    calls = [n for n in ast.walk(ast.parse((ROOT / "bench" / "cli" / "__init__.py").read_text()))
             if isinstance(n, ast.Call) and getattr(n.func, "attr", "") == "import_module"]
    assert len(calls) == 1
    arg = calls[0].args[0]
    assert isinstance(arg, ast.JoinedStr) and arg.values[0].value == "bench.cli."
    with pytest.raises(ValueError, match=r"unknown driver 'os\.system'; known: cia402, "):
        registry.driver_class("os.system")
    with pytest.raises(ValueError, match=r"unknown driver 'os'"):
        registry.driver_class("os")


@pytest.mark.parametrize("driver", ["os.system", "subprocess", "builtins.eval",
                                    "drivers.zaber:ZaberAxis", "../../x"])
def test_a_rig_naming_an_unknown_driver_is_refused(tmp_path, capsys, monkeypatch, driver):
    import sys as _sys

    calls = []
    monkeypatch.setattr(os, "system", lambda *a: calls.append(a) or 0)
    text = (RIGS / "sim.toml").read_text().replace('driver = "modbus-drive"',
                                                   f'driver = "{driver}"', 1)
    assert f'driver = "{driver}"' in text
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    mods = set(_sys.modules)
    code = main(["scan", str(ROOT / "scenes" / "point.toml"), "--rig", str(rig),
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    line, = err.splitlines()
    assert line.startswith(f"bench: {rig}:axes.ns.driver: must be one of 'cia402', ")
    assert f"got '{driver}'" in line
    assert calls == [] and not (tmp_path / "out").exists()
    assert not {m for m in set(_sys.modules) - mods if m in ("subprocess", "builtins.eval")}


# --------------------------------------------------------------------------- output paths

SCENE = """
name = "paths"
[mirror]
mode = "planar"
[region]
kind = "point"
ew_deg = 1.0
ns_deg = 1.0
[frame]
ew_deg = 1.0
ns_deg = 1.0
[scan]
repeats = 2
[criteria]
max_urad = 10000.0
[output]
stem = {stem}
"""


@pytest.mark.parametrize("stem", ['"../../etc/x"', '"/etc/x"', '"a/b"', '".."', '"..x/y"',
                                  '"x\\\\..\\\\y"', '""', '"~/x"', '"-rf"', '"x/"'])
@pytest.mark.parametrize("command", ["scan", "sweep", "plan"])
def test_output_names_cannot_leave_the_output_folder(tmp_path, capsys, stem, command):
    scene = tmp_path / "in" / "scene.toml"
    scene.parent.mkdir()
    scene.write_text(SCENE.format(stem=stem))
    out = tmp_path / "in" / "out"
    argv = [command, str(scene)]
    argv += {"scan": ["--out", str(out)], "sweep": ["--settle", "0,0.01", "--out", str(out)],
             "plan": []}[command]
    before = sorted(p for p in tmp_path.rglob("*"))
    assert main(argv) == 2
    err = capsys.readouterr().err
    line, = err.splitlines()
    assert line.startswith(f"bench: {scene}:output.stem: must be a plain file stem"), line
    assert sorted(p for p in tmp_path.rglob("*")) == before  # nothing written anywhere


def test_a_symlink_in_the_output_folder_cannot_redirect_a_scene_output(tmp_path, capsys):
    """``bench sweep`` writes ``<out>/sweep-<stem>.csv/.png``; a symlink planted there that
    points outside is refused (exit 2, naming the stem) before any run, and the target is
    left untouched."""
    scene = tmp_path / "scene.toml"
    scene.write_text(SCENE.format(stem='"paths"'))
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "outside" / "precious.txt"
    victim.parent.mkdir()
    victim.write_text("keep me")
    for name in ("sweep-paths.csv", "sweep-paths.png"):
        (out / name).symlink_to(victim)
        code = main(["sweep", str(scene), "--settle", "0,0.01", "--out", str(out)])
        err = capsys.readouterr().err
        line, = err.splitlines()
        assert code == 2
        assert line.startswith(f"bench: {scene}:output.stem: ") and name in line, line
        assert "outside the output folder" in line
        assert victim.read_text() == "keep me"
        assert not (out / "runlog.sqlite").exists()  # refused before any run: nothing moved
        (out / name).unlink()
    # a symlinked output folder as a whole is the operator's choice, and is allowed
    real = tmp_path / "real-out"
    real.mkdir()
    (tmp_path / "link-out").symlink_to(real)
    assert main(["sweep", str(scene), "--settle", "0", "--out", str(tmp_path / "link-out")]) == 0
    capsys.readouterr()
    assert (real / "sweep-paths.csv").is_file() and victim.read_text() == "keep me"

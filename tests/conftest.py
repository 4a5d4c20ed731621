"""Suite-wide fixtures. The autouse leak check fails any test that leaves behind a
thread, an open socket / PTY / serial port, or an open python-can bus.

Property tests: every run is deterministic. With no ``--hypothesis-seed`` the
``deterministic`` profile derandomises every property test (the examples are a function of
the test and of the pinned hypothesis version in constraints.txt) and keeps no example
database, so a failure found once on one machine cannot leak into the next run. With
``--hypothesis-seed N`` the ``seeded`` profile draws from that seed instead: the suite must
pass under any seed (try 1, 2 and 3 before calling a property suite done)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from hypothesis import settings

settings.register_profile("deterministic", derandomize=True, database=None, print_blob=True)
settings.register_profile("seeded", derandomize=False, database=None, print_blob=True)
# Loaded at import, before any test module builds its settings objects from the default.
settings.load_profile("deterministic")


def _open_fds() -> dict[int, str]:
    out = {}
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(("socket:", "/dev/pts", "/dev/ptmx", "/dev/tty")):
            out[int(fd)] = target
    return out


def _live_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.is_alive()}


def _virtual_can_channels() -> int:
    mod = sys.modules.get("can.interfaces.virtual")
    if mod is None:
        return 0
    return sum(len(v) for v in getattr(mod, "channels", {}).values())


@pytest.fixture(autouse=True)
def no_leaks(request):
    """Fail a test that leaks a thread, a port or a bus (after a short grace period)."""
    if request.node.get_closest_marker("allow_leaks"):
        yield
        return
    threads0, fds0, can0 = _live_threads(), _open_fds(), _virtual_can_channels()
    yield
    deadline = time.monotonic() + 2.0
    while True:
        threads = {t for t in _live_threads() - threads0 if not t.daemon or t.name != "pydevd"}
        fds = {fd: tgt for fd, tgt in _open_fds().items() if fds0.get(fd) != tgt}
        can_open = _virtual_can_channels() - can0
        if not threads and not fds and can_open <= 0:
            return
        if time.monotonic() > deadline:
            break
        time.sleep(0.02)
    problems = []
    if threads:
        problems.append("threads: " + ", ".join(sorted(t.name for t in threads)))
    if fds:
        problems.append("fds: " + ", ".join(f"{k}->{v}" for k, v in sorted(fds.items())))
    if can_open > 0:
        problems.append(f"{can_open} python-can virtual bus(es) not shut down")
    pytest.fail("test leaked " + "; ".join(problems), pytrace=False)


@pytest.fixture(autouse=True, scope="session")
def eds_parsed_once_per_file():
    """The canopen package's ``import_od`` memoised for this test process: an EDS file (by real
    path, mtime, size and node id) is parsed once, and every caller gets its own deep copy of
    that parse, as independent as a fresh one. The CANopen fakes and drivers build a node, and
    parse its EDS again, for every test (~20 ms a parse, ~400 parses in tests/contract alone).
    A file that fails to parse is never cached: it raises, every time, as before."""
    import copy

    import canopen
    import canopen.node.base as node_base

    real = node_base.import_od
    parsed: dict = {}

    def import_od(source, node_id=None):
        if not isinstance(source, (str, os.PathLike)):  # file objects, XML trees, None
            return real(source, node_id)
        try:
            st = os.stat(source)
        except OSError:
            return real(source, node_id)  # its own error
        key = (os.path.realpath(source), st.st_mtime_ns, st.st_size, node_id)
        if key not in parsed:
            parsed[key] = real(source, node_id)
        return copy.deepcopy(parsed[key])

    mp = pytest.MonkeyPatch()
    mp.setattr(node_base, "import_od", import_od)
    mp.setattr(canopen, "import_od", import_od)
    yield
    mp.undo()


def pytest_collection_modifyitems(session, config, items):
    """Modules with a test marked ``slow`` run first, each module's tests still together and in
    their own order (a stable sort: nothing else moves). Under ``-n 2`` the long tests then
    start while the many short ones remain to balance the workers, instead of ending the run
    on one worker while the other waits. The same tests run either way; only when."""
    slow = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow)


def pytest_configure(config):
    if config.getoption("hypothesis_seed", None) is not None and not config.getoption(
            "hypothesis_profile", None):
        settings.load_profile("seeded")
    config.addinivalue_line("markers", "allow_leaks: skip the leak check (say why)")


# -- `bench sim serve` as a child process (tests/fakes/test_sim_serve.py, tests/bench/test_probe.py)
SIM_SERVE_READY_TIMEOUT = 30.0


class Server:
    """A ``bench sim serve`` child process; ``endpoints`` once it said it is ready."""

    def __init__(self, *args):
        self.proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "sim", "serve", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.ready = None

        def wait_ready():  # ends at the ready line (or EOF): no blocking read in the test itself
            self.ready = self.proc.stderr.readline()

        t = threading.Thread(target=wait_ready)
        t.start()
        t.join(SIM_SERVE_READY_TIMEOUT)
        if t.is_alive():
            self.proc.kill()
            t.join()
            pytest.fail("bench sim serve did not get ready")
        assert self.ready.startswith("bench sim serve: ready, "), self.ready
        n = int(self.ready.split("ready, ")[1].split()[0])
        # every endpoint line was flushed before the ready line
        self.endpoints = [json.loads(self.proc.stdout.readline()) for _ in range(n)]

    def stop(self, sig=signal.SIGINT):
        self.proc.send_signal(sig)
        out, err = self.proc.communicate(timeout=30)
        self.proc.stdout.close()
        self.proc.stderr.close()
        return self.proc.returncode, out, err

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()
        for f in (self.proc.stdout, self.proc.stderr):
            if not f.closed:
                f.close()


@pytest.fixture
def server_factory():
    started = []

    def start(*args):
        s = Server(*args)
        started.append(s)
        return s

    yield start
    for s in started:
        s.kill()

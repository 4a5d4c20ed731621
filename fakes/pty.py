"""The serial plumbing of the fakes: a PTY whose slave path a driver opens like a device (a
pyserial port), served line by line by one thread. The Zaber and ELCOMAT emulators are
:class:`PtyPort` subclasses; each answers the lines of its own protocol.
"""
from __future__ import annotations

import os
import select
import threading
import tty


class PtyPort:
    """A pseudo-terminal served by a thread: bytes written to ``address`` arrive at
    :meth:`handle_line` one line at a time; :meth:`send` answers. Also used by the
    autocollimator fake. ``close()`` stops the thread and closes both ends."""

    name = "pty"

    def __init__(self):
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)           # no echo, no line discipline: a plain byte pipe
        self.address = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        self._thread: threading.Thread | None = None
        self._fd_lock = threading.Lock()
        self._stopping = False
        self.disconnected = False

    def start(self):
        """Start serving; returns self."""
        self._thread = threading.Thread(target=self._serve, name=f"{self.name}-pty", daemon=True)
        self._thread.start()
        return self

    def _serve(self) -> None:
        buf = bytearray()
        while True:
            try:
                ready, _, _ = select.select([self._master, self._wake_r], [], [])
            except (OSError, ValueError):
                return
            if self._wake_r in ready or self._stopping:
                return
            try:
                data = os.read(self._master, 4096)
            except OSError:
                return
            if not data:
                return
            buf += data
            while True:
                cut = [i for i in (buf.find(b"\r"), buf.find(b"\n")) if i >= 0]
                if not cut:
                    break
                i = min(cut)
                line = bytes(buf[:i])
                del buf[:i + 1]
                if line:
                    self.handle_line(line)
                if self.disconnected:
                    return

    def handle_line(self, line: bytes) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        """Write ``data`` to the client (ignored once disconnected)."""
        with self._fd_lock:
            if self._master >= 0:
                try:
                    os.write(self._master, data)
                except OSError:
                    pass

    def disconnect(self) -> None:
        """Injected fault: close the PTY (both ends) so the client's port goes dead."""
        self.disconnected = True
        with self._fd_lock:
            for fd in (self._master, self._slave):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = -1

    def close(self) -> None:
        """Stop the thread and release every descriptor."""
        self._stopping = True
        if self._wake_w >= 0:
            os.write(self._wake_w, b"x")
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        with self._fd_lock:
            for fd in (self._master, self._slave, self._wake_r, self._wake_w):
                if fd >= 0:
                    os.close(fd)
            self._master = self._slave = self._wake_r = self._wake_w = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

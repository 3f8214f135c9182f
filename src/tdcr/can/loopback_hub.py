"""The wire of the `tdcr_loopback` CAN bus: a frame hub on a loopback TCP port (see tdcr.can.loopback).

Kept free of python-can and of the rest of the package, so `python -m tdcr.can.loopback_hub HOST PORT`
starts in a few tens of milliseconds: the buses start it as a process of its own on demand, so the
forwarding never waits for the interpreter lock of a busy process (measured: a hub thread inside the
emulated devices' process delayed SYNC -> TPDO round trips past the drivers' 250 ms PDO watchdog at a
load average of 20; docs/can.md "Cross-process CAN").
"""

from __future__ import annotations

import contextlib
import os
import selectors
import socket
import struct
import sys
import threading
import time

RECORD = struct.Struct("<dIBB2x8s")
# The hub's first record on a new connection: "you are on the wire" (a bus's connect returns only after
# it, so a frame sent right after another bus connected reaches that bus).
WELCOME = RECORD.pack(0.0, 0, 0x80, 0, b"TDCRHUB\0")
IDLE_EXIT = 3.0      # s: an on-demand hub process ends this long after its last bus disconnected


class LoopbackHub:
    """The wire: accepts buses on (host, port) and forwards every record to all other connections.

    Never blocks on a slow reader: a record that does not fit a connection's socket buffer (that process
    has not read for a long while) is dropped for that reader and counted, like a receive overrun of a
    CAN controller; the other readers are not held up.
    """

    def __init__(self, host: str, port: int, *, idle_exit: float = 0.0) -> None:
        """`idle_exit` > 0: stop that many seconds after the last connection closed (a hub process
        started on demand ends with the buses that used it)."""
        self.host, self.port = host, port
        self.idle_exit = idle_exit
        self._idle_since: float | None = None
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._server = socket.socket(family, socket.SOCK_STREAM)
        try:
            self._server.bind((host, port))       # no SO_REUSEADDR: a second hub on the port must fail
            self._server.listen(64)
        except OSError:
            self._server.close()
            raise
        self._server.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._server, selectors.EVENT_READ, None)
        self._conns: dict[socket.socket, bytearray] = {}
        self._stop = threading.Event()
        self.forwarded = 0
        self.overruns = 0
        self._thread = threading.Thread(target=self._run, name=f"tdcr-can-hub-{port}", daemon=True)

    def start(self) -> LoopbackHub:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def wait(self) -> None:
        self._thread.join()

    def _drop(self, conn: socket.socket) -> None:
        self._conns.pop(conn, None)
        if not self._conns:
            self._idle_since = time.monotonic()
        try:
            self._sel.unregister(conn)
        except (KeyError, ValueError):
            pass
        conn.close()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                for key, _ in self._sel.select(timeout=0.2):
                    if key.data is None:
                        self._accept()
                    else:
                        self._read(key.fileobj)
                if self.idle_exit > 0 and self._idle_since is not None and not self._conns \
                        and time.monotonic() - self._idle_since > self.idle_exit:
                    return
        finally:
            for conn in list(self._conns):
                self._drop(conn)
            self._sel.close()
            self._server.close()

    def _accept(self) -> None:
        try:
            conn, _ = self._server.accept()
        except BlockingIOError:
            return
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            conn.sendall(WELCOME)
        except OSError:
            conn.close()
            return
        conn.setblocking(False)
        self._conns[conn] = bytearray()
        self._sel.register(conn, selectors.EVENT_READ, "conn")

    def _read(self, conn: socket.socket) -> None:
        try:
            chunk = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(conn)
            return
        buf = self._conns[conn]
        buf += chunk
        n = len(buf) - len(buf) % RECORD.size
        if not n:
            return
        out = bytes(buf[:n])
        del buf[:n]
        for other in list(self._conns):
            if other is conn:
                continue
            try:
                sent = other.send(out)
            except BlockingIOError:
                sent = 0
            except OSError:
                self._drop(other)
                continue
            if sent < len(out):
                # a partial record would corrupt that stream: finish it, drop the rest (counted)
                rest = (RECORD.size - sent % RECORD.size) % RECORD.size
                if rest:
                    other.setblocking(True)
                    try:
                        other.sendall(out[sent:sent + rest])
                    except OSError:
                        self._drop(other)
                        continue
                    finally:
                        if other.fileno() >= 0:
                            other.setblocking(False)
                self.overruns += (len(out) - sent - rest) // RECORD.size
            self.forwarded += (sent + RECORD.size - 1) // RECORD.size



def main(argv: list[str] | None = None) -> int:
    """`python -m tdcr.can.loopback_hub HOST PORT [IDLE_EXIT]`: exit 0 when idle, 3 if the port is taken."""
    args = sys.argv[1:] if argv is None else argv
    host, port = args[0], int(args[1])
    idle = float(args[2]) if len(args) > 2 else IDLE_EXIT
    try:
        hub = LoopbackHub(host, port, idle_exit=idle).start()
    except OSError as err:
        print(f"tdcr_loopback hub {host}:{port}: {err}", file=sys.stderr)
        return 3
    # The hub is the emulated wire: it runs at the priority of the devices' process that started it (the
    # launcher's TDCR_SCHED_FIFO, rig file `realtime.sim_rig`), else every frame waits behind the host's
    # normal-priority work between two SCHED_FIFO processes.
    from tdcr.errors import ConfigError
    from tdcr.rate import take_launcher_priority

    with contextlib.suppress(ConfigError):    # a bad value is the starting node's error to report
        take_launcher_priority()
    parent = os.getppid()

    def orphan_watch() -> None:          # the process that started us is gone: stop with it
        while hub._thread.is_alive():
            if os.getppid() != parent and not hub._conns:
                hub.stop()
                return
            time.sleep(0.5)

    threading.Thread(target=orphan_watch, daemon=True).start()
    try:
        hub.wait()
    except KeyboardInterrupt:
        hub.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

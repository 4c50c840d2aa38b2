"""A CAN bus between processes on this machine: a hub on a Unix-domain socket and a python-can
``BusABC`` client for it.

The hub (:class:`CanHub`) accepts clients on a Unix-domain socket path and forwards every frame a
client sends to every other client, like the wires of a CAN bus (no arbitration delays, no loss).
:class:`UnixSocketBus` is an ordinary python-can bus on it, so ``Notifier``, ``Listener``, filters
and ``can.Bus(interface="microcosim-unix", channel=path)`` (entry point) all work. Nothing leaves
the machine: only ``AF_UNIX`` sockets are used.

Wire format: one 24-byte record per frame, little endian: ``timestamp`` (f64, s), ``arbitration_id``
(u32), ``flags`` (u8: bit 0 extended id, bit 1 remote, bit 2 error frame), ``dlc`` (u8), 2 bytes
padding, ``data`` (8 bytes, zero padded).

For fault injection a client can be put in bus-off for a while (:meth:`UnixSocketBus.bus_off`):
its ``state`` is then ``BusState.ERROR`` and ``send`` raises ``CanOperationError``, as a CAN
controller in bus-off does.
"""

from __future__ import annotations

import logging
import os
import select
import socket
import struct
import threading
import time

import can

log = logging.getLogger("microcosim.hw")

REC = struct.Struct("<dIBB2x8s")
EXT, RTR, ERR = 1, 2, 4


def pack(msg: can.Message) -> bytes:
    flags = (EXT if msg.is_extended_id else 0) | (RTR if msg.is_remote_frame else 0) | \
        (ERR if msg.is_error_frame else 0)
    data = bytes(msg.data)[:8]
    return REC.pack(msg.timestamp or time.time(), msg.arbitration_id, flags, msg.dlc, data.ljust(8, b"\0"))


def unpack(rec: bytes, channel=None) -> can.Message:
    ts, aid, flags, dlc, data = REC.unpack(rec)
    return can.Message(timestamp=ts, arbitration_id=aid, is_extended_id=bool(flags & EXT),
                       is_remote_frame=bool(flags & RTR), is_error_frame=bool(flags & ERR), dlc=dlc,
                       data=data[:min(dlc, 8)], channel=channel, check=False)


class UnixSocketBus(can.BusABC):
    """python-can bus on a :class:`CanHub` (``channel`` = the hub's socket path)."""

    def __init__(self, channel, can_filters=None, connect_timeout: float = 2.0, **kwargs):
        self.channel = str(channel)
        self.channel_info = f"unix socket {self.channel}"
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        deadline = time.monotonic() + connect_timeout
        while True:
            try:
                self._sock.connect(self.channel)
                break
            except (FileNotFoundError, ConnectionRefusedError) as e:
                if time.monotonic() > deadline:
                    self._sock.close()
                    raise can.CanInitializationError(f"no CAN hub at {self.channel!r}: {e}") from None
                time.sleep(0.01)
        self._buf = b""
        self._lock = threading.Lock()
        self._closed = False
        self._off_until = 0.0
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    # -- fault injection
    def bus_off(self, seconds: float) -> None:
        """Behave as a controller in bus-off for ``seconds`` (state ERROR, send raises)."""
        self._off_until = time.monotonic() + float(seconds)

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if time.monotonic() < self._off_until else can.BusState.ACTIVE

    @state.setter
    def state(self, value):
        raise NotImplementedError("the state of a microcosim-unix bus cannot be set")

    # -- python-can interface
    def send(self, msg: can.Message, timeout=None) -> None:
        if self._closed:
            raise can.CanOperationError(f"cannot send on closed bus {self.channel!r}")
        if time.monotonic() < self._off_until:
            raise can.CanOperationError(f"bus {self.channel!r} is bus-off")
        rec = pack(msg)
        with self._lock:
            try:
                self._sock.sendall(rec)
            except OSError as e:
                raise can.CanOperationError(f"send on {self.channel!r} failed: {e}") from e

    def _recv_internal(self, timeout):
        if self._closed:
            raise can.CanOperationError(f"cannot receive on closed bus {self.channel!r}")
        deadline = None if timeout is None else time.monotonic() + timeout
        while len(self._buf) < REC.size:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                r, _, _ = select.select([self._sock], [], [], remaining)
            except (OSError, ValueError) as e:
                raise can.CanOperationError(f"receive on {self.channel!r} failed: {e}") from e
            if not r:
                return None, False
            try:
                chunk = self._sock.recv(65536)
            except OSError as e:
                raise can.CanOperationError(f"receive on {self.channel!r} failed: {e}") from e
            if not chunk:
                raise can.CanOperationError(f"the CAN hub at {self.channel!r} closed the connection")
            self._buf += chunk
        rec, self._buf = self._buf[:REC.size], self._buf[REC.size:]
        return unpack(rec, self.channel), False

    def fileno(self):
        return self._sock.fileno()

    def shutdown(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._sock.close()
            except OSError:
                pass
        super().shutdown()


class CanHub:
    """Forward every frame from one client to all the others (a thread; ``close()`` to stop)."""

    def __init__(self, path: str):
        self.path = str(path)
        if os.path.exists(self.path):
            os.unlink(self.path)
        self._srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._srv.bind(self.path)
        self._srv.listen(16)
        self._clients: dict[socket.socket, bytes] = {}
        self._deaf: set = set()
        self._run = True
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._serve, name=f"can-hub {self.path}", daemon=True)
        self._thread.start()

    def _serve(self):
        while self._run:
            socks = [self._srv, self._wake_r, *self._clients]
            try:
                ready, _, _ = select.select(socks, [], [], 0.5)
            except (OSError, ValueError):
                continue
            for s in ready:
                if s is self._srv:
                    c, _ = self._srv.accept()
                    self._clients[c] = b""
                elif s == self._wake_r:
                    os.read(self._wake_r, 64)
                else:
                    try:
                        chunk = s.recv(65536)
                    except OSError:
                        chunk = b""
                    if not chunk:
                        self._drop(s)
                        continue
                    buf = self._clients.get(s, b"") + chunk
                    n = len(buf) - len(buf) % REC.size
                    self._clients[s] = buf[n:]
                    if n:
                        for other in list(self._clients):
                            if other is not s and other not in self._deaf:
                                try:
                                    other.sendall(buf[:n])
                                except OSError:      # gone: read what it sent until its EOF
                                    self._deaf.add(other)

    def _drop(self, s):
        self._clients.pop(s, None)
        self._deaf.discard(s)
        try:
            s.close()
        except OSError:
            pass

    def close(self):
        self._run = False
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=2.0)
        for s in list(self._clients):
            self._drop(s)
        self._srv.close()
        os.close(self._wake_r)
        os.close(self._wake_w)
        if os.path.exists(self.path):
            os.unlink(self.path)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_bus(interface: str, channel, can_filters=None, **kwargs) -> can.BusABC:
    """A python-can bus; ``interface="unix"`` (or ``"microcosim-unix"``) is :class:`UnixSocketBus`
    whether or not the entry point is installed."""
    if interface in ("unix", "microcosim-unix"):
        return UnixSocketBus(channel, can_filters=can_filters, **kwargs)
    return can.Bus(interface=interface, channel=channel, can_filters=can_filters, **kwargs)

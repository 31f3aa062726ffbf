"""A minimal Oculus stand-in for driver tests: real capture bytes over real sockets on 127.0.0.1.

It broadcasts status datagrams to a UDP port, accepts the driver's TCP connection, records the
fire messages it receives, and streams the given ping messages (with dummies and garbage in
between). Knobs let a test drop the link, stop the status or the data, or go to standby.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

from . import wire


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class OculusStandIn:
    def __init__(
        self,
        pings: list[bytes],
        status_port: int,
        *,
        rate_hz: float = 25.0,
        part_number: int = 1042,
        garbage: bytes = b"SO\x00\x01garbage\x53",
    ) -> None:
        self.pings = pings
        self.status_port = status_port
        self.rate_hz = rate_hz
        self.part_number = part_number
        self.garbage = garbage
        self.fire_messages: list[bytes] = []
        self.connections = 0
        self.pings_sent = 0
        self.send_status = threading.Event()
        self.send_status.set()
        self.send_data = threading.Event()
        self.send_data.set()
        self.standby = False  # only dummies, as a sonar at ping rate 5
        self.drop_after: int | None = None  # pings in the current connection before a forced close
        self._stop = threading.Event()
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", 0))
        self._server.listen(4)
        self._server.settimeout(0.1)
        self.tcp_port = int(self._server.getsockname()[1])
        self._threads = [
            threading.Thread(target=self._status_loop, daemon=True),
            threading.Thread(target=self._accept_loop, daemon=True),
        ]

    def __enter__(self) -> OculusStandIn:
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(3.0)
        self._server.close()

    def _status_loop(self) -> None:
        dg = wire.status_datagram(part_number=self.part_number, ip="127.0.0.1")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not self._stop.is_set():
                if self.send_status.is_set():
                    s.sendto(dg, ("127.0.0.1", self.status_port))
                time.sleep(0.1)

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            self.connections += 1
            try:
                self._serve(conn)
            except OSError:
                pass
            finally:
                try:
                    conn.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                conn.close()

    def _read_fire(self, conn: socket.socket, buf: bytearray) -> None:
        conn.settimeout(0.0)
        try:
            while True:
                data = conn.recv(4096)
                if not data:
                    raise OSError("driver closed")
                buf += data
        except BlockingIOError:
            pass
        while len(buf) >= 16:
            size = 16 + struct.unpack_from("<I", buf, 10)[0]
            if len(buf) < size:
                break
            self.fire_messages.append(bytes(buf[:size]))
            del buf[:size]

    def _serve(self, conn: socket.socket) -> None:
        buf = bytearray()
        sent_here = 0
        i = 0
        period = 1.0 / self.rate_hz
        while not self._stop.is_set():
            self._read_fire(conn, buf)
            if self.drop_after is not None and sent_here >= self.drop_after:
                self.drop_after = None
                return  # forced disconnect
            if self.send_data.is_set():
                conn.settimeout(2.0)
                if self.standby:
                    conn.sendall(wire.dummy())
                elif self.fire_messages:  # a sonar pings once configured
                    conn.sendall(self.garbage + self.pings[i % len(self.pings)] + wire.dummy())
                    i += 1
                    sent_here += 1
                    self.pings_sent += 1
            time.sleep(period)

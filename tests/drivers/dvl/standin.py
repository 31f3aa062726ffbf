"""Minimal DVL stand-ins for driver tests: a TCP server on 127.0.0.1 that streams device bytes.

``StreamServer`` sends what ``produce(connection_index, i)`` returns at ``rate_hz``, records
the lines the driver sends, answers them through ``respond(line)``, and can drop a link after
``drop_after`` sends. The A50 producer builds velocity / dead-reckoning / lock-loss / garbage
lines from the vendor's example reports with live time stamps on a DVL clock that is off.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable

from . import a50_examples as ex

Producer = Callable[[int, int], bytes]


class StreamServer:
    def __init__(
        self, produce: Producer, *, rate_hz: float = 50.0, respond: Callable[[bytes], bytes | None] | None = None
    ) -> None:
        self.produce = produce
        self.rate_hz = rate_hz
        self.respond = respond
        self.received_lines: list[bytes] = []
        self.connections = 0
        self.sent = 0
        self.drop_after: int | None = None
        self.pause = threading.Event()
        self._stop = threading.Event()
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", 0))
        self._server.listen(4)
        self._server.settimeout(0.1)
        self.port = int(self._server.getsockname()[1])
        self._thread = threading.Thread(target=self._accept_loop, daemon=True)

    def __enter__(self) -> StreamServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(3.0)
        self._server.close()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            index = self.connections
            self.connections += 1
            try:
                self._serve(conn, index)
            except OSError:
                pass
            finally:
                try:
                    conn.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                conn.close()

    def _serve(self, conn: socket.socket, index: int) -> None:
        buf = b""
        i = 0
        while not self._stop.is_set():
            conn.settimeout(0.0)
            try:
                while True:
                    data = conn.recv(4096)
                    if not data:
                        return
                    buf += data
            except BlockingIOError:
                pass
            conn.settimeout(2.0)
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                self.received_lines.append(line)
                reply = self.respond(line) if self.respond else None
                if reply:
                    conn.sendall(reply)
            if self.drop_after is not None and i >= self.drop_after:
                self.drop_after = None
                return
            if not self.pause.is_set():
                conn.sendall(self.produce(index, i))
                i += 1
                self.sent += 1
            time.sleep(1.0 / self.rate_hz)


DVL_CLOCK_OFFSET_US = -3_000_000  # the DVL's clock runs 3 s behind ours
LATENCY_US = 189_319  # validity -> transmission, as in the vendor example


def a50_line(index: int, i: int) -> bytes:
    """Velocity reports with live stamps; every 4th a dead-reckoning report, every 5th lock loss,
    every 7th a garbage line."""
    now_us = time.time_ns() // 1000 + DVL_CLOCK_OFFSET_US
    if i % 7 == 6:
        return b"{this is not json\n"
    if i % 4 == 3:
        dr = json.loads(ex.DEAD_RECKONING)
        dr["ts"] = now_us / 1e6
        dr["x"] = float(i)
        return (json.dumps(dr) + "\n").encode()
    v = json.loads(ex.LOCK_LOST if i % 5 == 4 else ex.VELOCITY)
    v["time_of_transmission"] = now_us
    v["time_of_validity"] = now_us - LATENCY_US
    v["vx"] = 0.5 if v["velocity_valid"] else 0.0
    return (json.dumps(v) + "\n").encode()


def a50_respond(line: bytes) -> bytes | None:
    cmd = json.loads(line)
    name = cmd.get("command")
    if name == "get_config":
        return ex.one_line(ex.GET_CONFIG_RESPONSE)
    if name == "calibrate_gyro":
        return None  # takes up to 15 s on the real unit; never answered here
    return (
        json.dumps(
            {
                "response_to": name,
                "success": True,
                "error_message": "",
                "result": None,
                "format": "json_v3.1",
                "type": "response",
            }
        )
        + "\n"
    ).encode()

"""Oculus M750d / M1200d emulator: UDP status datagrams and the TCP command/data stream.

Behaves like the device as the drivers see it (docs/protocols.md section 1): a 142-byte status
datagram every ``status_period_s`` to ``status_addr`` (loopback 52102 by default); a TCP server
(52100) that accepts simple-fire messages v1 (including the 53-byte ``msgVersion 0,
payloadSize 0`` form some drivers send) and v2, then streams simple ping results of the same
version in the requested mode, range, gain, gamma, 8/16 bit, 256/512 beams, with gain rows when
asked; ``messageDummy`` keep-alives while in standby (ping rate 5) or before any fire message.
In high-frequency mode the echoed gain is clamped to 40-100 % as the real firmware does.
Malformed input is counted and skipped (resync on the 0x53 0x4F magic).
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import dataclass, replace

import numpy as np

from drivers.oculus.protocol import PING_RATE_HZ
from drivers.oculus.protocol import PING_RATE_STANDBY as STANDBY
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.emulators import oculus_wire as ow
from onboard.harness.sim.emulators.base import Emulator, SimClock
from onboard.harness.sim.prerendered import SONAR_STREAM, PrerenderedFeed, ping_image, ping_matches
from onboard.harness.sim.sonar import (
    MODES,
    PART_NUMBERS,
    bearing_table_cdeg,
    device_range_resolution,
    speed_of_sound,
)


@dataclass
class OculusCounters:
    fire_messages: int = 0
    pings_sent: int = 0
    dummies_sent: int = 0
    status_sent: int = 0
    bad_bytes: int = 0
    unknown_messages: int = 0
    clients_accepted: int = 0
    pings_prerendered: int = 0  # sent from the pre-rendered dive (no rendering on this computer)
    pings_rendered_live: int = 0  # rendered here: no pre-rendered dive, past its end, or other settings asked


class OculusEmulator(Emulator):
    name = "oculus"

    def __init__(
        self,
        sim: Simulation,
        clock: SimClock,
        *,
        host: str = "127.0.0.1",
        tcp_port: int = 52100,
        status_addr: tuple[str, int] = ("127.0.0.1", 52102),
        status_period_s: float = 1.0,
        dummy_period_s: float = 1.0,
        prerendered: PrerenderedFeed | None = None,
    ) -> None:
        super().__init__()
        self.sim = sim
        self.prerendered = prerendered  # pings of the dive rendered beforehand (onboard.harness.sim.prerendered)
        self.clock = clock
        self.host = host
        self.requested_port = tcp_port
        self.port = tcp_port
        self.status_addr = status_addr
        self.status_period_s = status_period_s
        self.dummy_period_s = dummy_period_s
        self.model = sim.scenario.sonar.model
        self.device_id = sim.scenario.sonar.device_id
        self.counters = OculusCounters()
        self.fire: ow.FireRequest | None = None
        self.last_fire: ow.FireRequest | None = None
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._fire_event = threading.Event()
        self._seed = sim.scenario.seed
        self._ping_id = 0
        self._server: socket.socket | None = None
        self._udp: socket.socket | None = None

    # --- life cycle ---------------------------------------------------------------------------

    def _open(self) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.host, self.requested_port))
        srv.listen(4)
        srv.settimeout(0.2)
        self._server = srv
        self.port = srv.getsockname()[1]
        self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._udp.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.fire = None  # a power cycle forgets the configuration
        self._spawn(self._accept_loop, name="accept")
        self._spawn(self._status_loop, name="status")
        self._spawn(self._data_loop, name="data")

    def _close(self) -> None:
        self._fire_event.set()
        for s in (self._server, self._udp):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    @property
    def connected(self) -> int:
        with self._lock:
            return len(self._clients)

    # --- status -------------------------------------------------------------------------------

    def _status_loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                peer = self._clients[0].getpeername()[0] if self._clients else "0.0.0.0"
            info = ow.StatusInfo(
                device_id=self.device_id,
                part_number=PART_NUMBERS[self.model],
                ip=self.host if self.host != "0.0.0.0" else "127.0.0.1",
                connected_ip=peer,
                pressure_bar=1.013
                + self.sim.scenario.water.density_kgm3
                * 9.80665
                * float(self.sim.traj.pose(self.clock.now_s())[0][0, 2])
                / 1e5,
            )
            try:
                self._udp.sendto(ow.status_message(info), self.status_addr)  # type: ignore[union-attr]
                self.counters.status_sent += 1
            except OSError as exc:
                if self._stop.is_set():
                    return
                self.errors += 1
                self.last_error = f"status: {exc}"
            if self._sleep(self.status_period_s):
                return

    # --- TCP ------------------------------------------------------------------------------------

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _addr = self._server.accept()  # type: ignore[union-attr]
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn.settimeout(0.5)
            with self._lock:
                self._clients.append(conn)
            self.counters.clients_accepted += 1
            self._spawn(self._reader, conn, name="reader")

    def _drop(self, conn: socket.socket) -> None:
        with self._lock:
            if conn in self._clients:
                self._clients.remove(conn)
        try:
            conn.close()
        except OSError:
            pass

    def _reader(self, conn: socket.socket) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            self._parse(buf)
        self._drop(conn)

    def _parse(self, buf: bytearray) -> None:
        while len(buf) >= ow.HEADER.size:
            magic, _src, _dst, msg_id, version, payload, _sp = ow.HEADER.unpack_from(buf, 0)
            if magic != ow.OCULUS_ID:
                idx = buf.find(b"\x53\x4f", 1)
                drop = idx if idx > 0 else len(buf) - 1
                self.counters.bad_bytes += drop
                del buf[:drop]
                continue
            if msg_id == ow.MSG_SIMPLE_FIRE:
                need = ow.fire_body_size(version)
                body_len = payload if payload >= need else need  # v1 with payloadSize 0 still carries 37 bytes
                if len(buf) < ow.HEADER.size + body_len:
                    return
                body = bytes(buf[ow.HEADER.size : ow.HEADER.size + body_len])
                del buf[: ow.HEADER.size + body_len]
                self._on_fire(ow.parse_fire(version, body))
            else:
                if payload > 1 << 20:
                    self.counters.bad_bytes += 2
                    del buf[:2]
                    continue
                if len(buf) < ow.HEADER.size + payload:
                    return
                del buf[: ow.HEADER.size + payload]
                self.counters.unknown_messages += 1

    def _on_fire(self, fire: ow.FireRequest) -> None:
        self.counters.fire_messages += 1
        if fire.master_mode not in (1, 2):
            self.counters.unknown_messages += 1
            return
        self.fire = fire
        self.last_fire = fire
        self._fire_event.set()

    # --- pings ----------------------------------------------------------------------------------

    def settings_for(self, fire: ow.FireRequest):
        """The sonar settings a fire message selects (range clamped to the mode's maximum)."""
        base = self.sim.sonar_settings()
        _h, _v, _f, _bw, max_range = MODES[(self.model, fire.master_mode)]
        rng_m = fire.range_value if fire.flags & ow.FLAG_RANGE_METRES else max_range * fire.range_value / 100.0
        rng_m = float(min(max(rng_m, 0.1), max_range))
        gain = float(min(max(fire.gain_percent, 0.0), 100.0))
        return replace(
            base,
            master_mode=fire.master_mode,
            range_m=rng_m,
            range_resolution_m=device_range_resolution(rng_m, fire.master_mode),
            beams=fire.beams,
            gain_percent=gain,
            gamma=max(1, fire.gamma),
        )

    def encode_ping(
        self, fire: ow.FireRequest, t_s: float, image: np.ndarray | None = None, range_resolution_m: float | None = None
    ) -> bytes:
        """Render and encode one ping at sim time ``t_s`` for a fire request (``image``: a quantised
        [ranges, beams] fan image rendered beforehand for that instant, at ``range_resolution_m``)."""
        st = self.settings_for(fire)
        if range_resolution_m is not None:
            st = replace(st, range_resolution_m=float(range_resolution_m))
        if image is None:
            # one generator per ping, seeded like the offline writer's: same seed, same ping number, same speckle
            inten = self.sim.render_ping(t_s, st, np.random.default_rng([self._seed, 911, self._ping_id]))
            img = self.sim.sonar.quantise(inten, st, fire.bits)
            self.counters.pings_rendered_live += 1
        else:
            img = image
            self.counters.pings_prerendered += 1
        gains = self.sim.sonar.row_gains(st) if fire.gain_rows else None
        h_deg, _v, freq, _bw, _max = st.mode
        sos = (
            fire.speed_of_sound
            if fire.speed_of_sound > 0
            else speed_of_sound(self.sim.scenario.water.temperature_c, fire.salinity, 1.0)
        )
        _o, R_ws = self.sim.sonar_pose(t_s)
        yaw = math.degrees(math.atan2(R_ws[1, 0], R_ws[0, 0])) % 360.0
        pitch = math.degrees(math.asin(max(-1.0, min(1.0, -R_ws[2, 0]))))
        roll = math.degrees(math.atan2(R_ws[2, 1], R_ws[2, 2]))
        depth = float(self.sim.traj.pose(t_s)[0][0, 2])
        self._ping_id += 1
        info = ow.PingInfo(
            ping_id=self._ping_id,
            frequency_hz=freq,
            temperature_c=self.sim.scenario.water.temperature_c,
            pressure_bar=1.013 + self.sim.scenario.water.density_kgm3 * 9.80665 * depth / 1e5,
            speed_of_sound_used=sos,
            ping_start_time_s=t_s + 600.0,
            range_resolution_m=st.range_resolution_m,
            heading_deg=yaw,
            pitch_deg=pitch,
            roll_deg=roll,
        )
        echo_gain = 40.0 + 0.6 * st.gain_percent if fire.master_mode == 2 else st.gain_percent
        echo_range = fire.range_value
        return ow.simple_ping_result(
            fire, info, bearing_table_cdeg(st.beams, h_deg), img, gains, self.device_id, echo_gain, echo_range
        )

    def _ping_bytes(self, fire: ow.FireRequest, t_s: float) -> bytes | None:
        """The next ping for ``fire``: the pre-rendered one of the newest recorded instant at or before
        ``t_s`` (None while none is due), or rendered here when there is no pre-rendered dive, it is
        over, or the driver asked for other settings than it was rendered with."""
        feed = self.prerendered
        if feed is None:
            return self.encode_ping(fire, t_s)
        item = feed.take(SONAR_STREAM, t_s)
        if item is None:
            return self.encode_ping(fire, t_s) if feed.drained(SONAR_STREAM) else None
        t_rec, ping = item
        if not ping_matches(ping, self.settings_for(fire), fire.bits):
            return self.encode_ping(fire, t_s)
        return self.encode_ping(fire, t_rec, image=ping_image(ping), range_resolution_m=float(ping.range_resolution_m))

    def _send_all(self, data: bytes) -> int:
        with self._lock:
            clients = list(self._clients)
        sent = 0
        for c in clients:
            try:
                c.sendall(data)
                sent += 1
            except OSError:
                self._drop(c)
        return sent

    def _data_loop(self) -> None:
        next_dummy = time.monotonic()
        next_ping_sim = self.clock.now_s()
        while not self._stop.is_set():
            fire = self.fire
            if fire is None or fire.ping_rate == STANDBY or fire.ping_rate not in PING_RATE_HZ:
                now = time.monotonic()
                if now >= next_dummy:
                    if self._send_all(ow.dummy(self.device_id)):
                        self.counters.dummies_sent += 1
                    next_dummy = now + self.dummy_period_s
                self._fire_event.wait(timeout=max(0.01, min(0.2, next_dummy - time.monotonic())))
                self._fire_event.clear()
                next_ping_sim = self.clock.now_s()
                continue
            if not self.connected:
                if self._sleep(0.05):
                    return
                next_ping_sim = self.clock.now_s()
                continue
            delay = self.clock.wall_delay(next_ping_sim)
            if delay > 0:
                if self._sleep(min(delay, 0.2)):
                    return
                continue
            t_s = self.clock.now_s()
            data = self._ping_bytes(fire, t_s)
            if data is None:  # the pre-rendered ping of this instant is not due yet
                upcoming = self.prerendered.next_time(SONAR_STREAM, 0.05) if self.prerendered else None
                next_ping_sim = upcoming if upcoming is not None and upcoming > t_s else t_s + 0.01
                continue
            if self._send_all(data):
                self.counters.pings_sent += 1
            period = 1.0 / PING_RATE_HZ[fire.ping_rate]
            next_ping_sim = max(next_ping_sim + period, self.clock.now_s())

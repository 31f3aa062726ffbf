"""Water Linked DVL A50 emulator: the TCP JSON API (json_v3.3), docs/protocols.md section 2.1.

A TCP server (16171) sending newline-terminated JSON to every client: ``velocity`` reports at the
scenario's DVL rate (with ``transducers`` from the simulated beams, ``velocity_valid`` false on
lock loss) and ``position_local`` dead-reckoning reports; commands answered per client with
``{"response_to", "success", "error_message", "result", "format", "type": "response"}``:
get_config / set_config (validated), reset_dead_reckoning, calibrate_gyro, trigger_ping (only with
acoustics disabled), get_version_info and the time commands. Garbage lines get a failed response.
Velocities are in the DVL frame, rotated about z by ``mounting_rotation_offset``.
"""

from __future__ import annotations

import json
import math
import re
import socket
import threading
from dataclasses import dataclass

import numpy as np

from onboard.frames import rot_from_rpy_batch
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.emulators.base import Emulator, SimClock
from onboard.harness.sim.nav_sensors import DeadReckoning, DvlModel

FORMAT = "json_v3.3"
_RANGE_MODE = re.compile(r"^(auto|wt|=[0-4]|[0-4]<=[0-4])$")


@dataclass
class A50Counters:
    velocity_sent: int = 0
    position_sent: int = 0
    commands: int = 0
    bad_lines: int = 0
    clients_accepted: int = 0


class A50Emulator(Emulator):
    name = "dvl"

    def __init__(self, sim: Simulation, clock: SimClock, *, host: str = "127.0.0.1", port: int = 16171) -> None:
        super().__init__()
        self.sim = sim
        self.clock = clock
        self.host = host
        self.requested_port = port
        self.port = port
        self.counters = A50Counters()
        self.config = {
            "speed_of_sound": 1475,
            "acoustic_enabled": True,
            "dark_mode_enabled": False,
            "mounting_rotation_offset": 0,
            "range_mode": "auto",
            "periodic_cycling_enabled": True,
        }
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._server: socket.socket | None = None
        self._triggers = 0
        self.commands_received: list[dict] = []

    def _open(self) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((self.host, self.requested_port))
        srv.listen(4)
        srv.settimeout(0.2)
        self._server = srv
        self.port = srv.getsockname()[1]
        self.model = DvlModel(self.sim.scenario, self.sim.traj, self.sim.world, name="dvl-live")
        self.dr = DeadReckoning()
        self._spawn(self._accept_loop, name="accept")
        self._spawn(self._report_loop, name="reports")

    def _close(self) -> None:
        if self._server is not None:
            try:
                self._server.close()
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

    # --- connections ----------------------------------------------------------------------------

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()  # type: ignore[union-attr]
            except TimeoutError:
                continue
            except OSError:
                return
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

    def _send(self, conn: socket.socket, obj: dict) -> None:
        try:
            conn.sendall((json.dumps(obj) + "\n").encode())
        except OSError:
            self._drop(conn)

    def _broadcast(self, obj: dict) -> int:
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            self._send(c, obj)
        return len(clients)

    def _reader(self, conn: socket.socket) -> None:
        buf = b""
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
            if len(buf) > 1 << 16 and b"\n" not in buf:
                self.counters.bad_lines += 1
                buf = b""
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                if line.strip():
                    self._send(conn, self.handle_command(line))
        self._drop(conn)

    # --- commands -------------------------------------------------------------------------------

    @staticmethod
    def _response(command: str, success: bool, error: str = "", result: object = None) -> dict:
        return {
            "response_to": command,
            "success": success,
            "error_message": error,
            "result": result,
            "format": FORMAT,
            "type": "response",
        }

    def handle_command(self, line: bytes) -> dict:
        """Answer one command line (JSON object with ``command`` and optional ``parameters``)."""
        try:
            msg = json.loads(line)
            if not isinstance(msg, dict) or not isinstance(msg.get("command"), str):
                raise ValueError("expected an object with a 'command' string")
        except (ValueError, UnicodeDecodeError) as exc:
            self.counters.bad_lines += 1
            return self._response("", False, f"invalid command: {exc}")
        self.counters.commands += 1
        self.commands_received.append(msg)
        del self.commands_received[:-100]
        cmd = msg["command"]
        params = msg.get("parameters") or {}
        if cmd == "get_config":
            return self._response(cmd, True, result=dict(self.config))
        if cmd == "set_config":
            err = self._set_config(params)
            return self._response(cmd, err == "", err)
        if cmd == "reset_dead_reckoning":
            self.dr.reset()
            return self._response(cmd, True)
        if cmd == "calibrate_gyro":
            return self._response(cmd, True)
        if cmd == "trigger_ping":
            if self.config["acoustic_enabled"]:
                return self._response(cmd, False, "trigger_ping requires acoustic_enabled = false")
            if self._triggers >= 15:
                return self._response(cmd, False, "trigger queue full")
            self._triggers += 1
            return self._response(cmd, True)
        if cmd == "get_version_info":
            return self._response(
                cmd,
                True,
                result={
                    "chipid": "0x0123456789abcdef",
                    "hardware_revision": 3,
                    "product_id": "21036",
                    "product_name": "DVL A50 (simulated)",
                    "variant": "A50",
                    "version_short": "2.7.2",
                    "version": "2.7.2 (oasis sim)",
                    "is_ready": True,
                },
            )
        if cmd == "get_time_status":
            return self._response(
                cmd,
                True,
                result={
                    "system_time": self._rfc3339(self.clock.unix_s(self.clock.now_s())),
                    "ntp_synced": True,
                    "ntp_synced_to": "127.0.0.1",
                    "ntp_seconds_since_last_sync": 12,
                },
            )
        if cmd in ("set_time_ntp", "set_time_manual", "force_sync_ntp"):
            return self._response(cmd, True)
        if cmd == "get_time_ntp":
            return self._response(cmd, True, result={"ntp_address": "auto"})
        return self._response(cmd, False, f"unknown command '{cmd}'")

    def _set_config(self, params: object) -> str:
        if not isinstance(params, dict):
            return "parameters must be an object"
        new = dict(self.config)
        for key, value in params.items():
            if key not in new:
                return f"unknown config key '{key}'"
            if key == "speed_of_sound":
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not 1000 <= value <= 2000:
                    return "speed_of_sound must be 1000..2000 m/s"
            elif key == "mounting_rotation_offset":
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 360:
                    return "mounting_rotation_offset must be 0..360 deg"
            elif key == "range_mode":
                if not isinstance(value, str) or not _RANGE_MODE.match(value):
                    return "range_mode must be auto, wt, =a or a<=b"
            elif not isinstance(value, bool):
                return f"{key} must be true or false"
            new[key] = value
        self.config = new
        return ""

    @staticmethod
    def _rfc3339(unix_s: float) -> str:
        import datetime

        return datetime.datetime.fromtimestamp(unix_s, tz=datetime.UTC).isoformat()

    # --- reports ----------------------------------------------------------------------------------

    def _rot(self, v: np.ndarray) -> np.ndarray:
        a = math.radians(float(self.config["mounting_rotation_offset"]))
        c, s = math.cos(a), math.sin(a)
        return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])

    def velocity_report(self, t_s: float, dt_ms: float) -> tuple[dict, np.ndarray, bool]:
        smp = self.model.sample(np.array([t_s]))
        valid = bool(smp.valid[0])
        v = self._rot(smp.velocity_dvl[0]) if valid else np.zeros(3)
        sig = float(smp.sigma[0])
        cov = (np.eye(3) * sig * sig).tolist()
        tov = int(self.clock.unix_s(t_s) * 1e6)
        transducers = []
        for k in range(4):
            d = float(smp.beam_distance[0, k])
            ok = d > 0 and valid
            transducers.append(
                {
                    "id": k,
                    "velocity": float(smp.beam_velocity[0, k]) if ok else 0.0,
                    "distance": d if ok else -1.0,
                    "rssi": -30.5 if ok else -95.0,
                    "nsd": -88.0,
                    "beam_valid": ok,
                }
            )
        report = {
            "time": round(dt_ms, 3),
            "vx": float(v[0]),
            "vy": float(v[1]),
            "vz": float(v[2]),
            "fom": float(smp.fom[0]),
            "covariance": cov,
            "altitude": float(smp.altitude[0]),
            "transducers": transducers,
            "velocity_valid": valid,
            "status": 0,
            "time_of_validity": tov,
            "time_of_transmission": tov + 4000,
            "format": FORMAT,
            "type": "velocity",
        }
        return report, smp.velocity_dvl[0], valid

    def _report_loop(self) -> None:
        spec = self.sim.scenario.dvl
        period = 1.0 / spec.rate_hz
        pos_period = 1.0 / spec.position_rate_hz
        t_next = self.clock.now_s()
        t_pos = t_next
        t_prev = None
        while not self._stop.is_set():
            delay = self.clock.wall_delay(t_next)
            if delay > 0:
                if self._sleep(min(delay, 0.2)):
                    return
                continue
            t = self.clock.now_s()
            t_next = max(t_next + period, t)
            acoustic = bool(self.config["acoustic_enabled"])
            if not acoustic and self._triggers == 0:
                continue
            if not acoustic:
                self._triggers -= 1
            dt_ms = (t - t_prev) * 1000.0 if t_prev is not None else period * 1000.0
            t_prev = t
            report, v_dvl, valid = self.velocity_report(t, dt_ms)
            _p, rpy = self.sim.traj.pose(t)
            R_wd = rot_from_rpy_batch(rpy[:, 0], rpy[:, 1], rpy[:, 2])[0] @ self.model.body_T_dvl.R
            pos, att = self.dr.update(t, v_dvl, valid, R_wd)
            if self._broadcast(report):
                self.counters.velocity_sent += 1
            if t >= t_pos:
                t_pos = t + pos_period
                p = self._rot(pos)
                msg = {
                    "ts": self.clock.unix_s(t),
                    "x": float(p[0]),
                    "y": float(p[1]),
                    "z": float(p[2]),
                    "std": 0.01 + 0.002 * t,
                    "roll": math.degrees(att[0]),
                    "pitch": math.degrees(att[1]),
                    "yaw": math.degrees(att[2]) + float(self.config["mounting_rotation_offset"]),
                    "status": 0,
                    "format": FORMAT,
                    "type": "position_local",
                }
                if self._broadcast(msg):
                    self.counters.position_sent += 1

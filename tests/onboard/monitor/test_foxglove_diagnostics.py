"""Foxglove bridge polish: /diagnostics (DiagnosticArray from every unit's health, STALE when silent)
and /location (LocationFix of the corrected position from the configured origin), received by a
foxglove.sdk.v1 websocket client and decoded with the advertised schemas."""

from __future__ import annotations

import asyncio
import json
import math
import struct
import time

import numpy as np
import pytest
import websockets

from onboard.bus import types as m
from onboard.config import OasisConfig
from onboard.monitor.foxglove_bridge import (
    DIAGNOSTICS_TYPE,
    FoxgloveBridge,
    ned_to_geodetic,
)
from tests.onboard.monitor.fake_vehicle import _odometry, health
from tests.onboard.monitor.test_foxglove_bridge import protobuf_class


def test_ned_offsets_become_latitude_and_longitude():
    lat, lon, alt = ned_to_geodetic(45.0, 7.0, 10.0, (1000.0, 1000.0, 5.0))
    # 1 km north is ~0.00899 deg at 45 deg; 1 km east ~0.01270 deg of longitude
    assert lat - 45.0 == pytest.approx(0.008993, rel=2e-3) and lon - 7.0 == pytest.approx(0.012682, rel=2e-3)
    assert alt == 5.0


def test_diagnostics_levels_follow_health_and_silence_is_stale():
    cfg = OasisConfig()
    bridge = FoxgloveBridge(cfg, "127.0.0.1", 0)
    try:
        bridge.handle("health/ekf", health(1, "ekf", state=0, status="DVL+IMU+depth", processed=7), 1)
        bridge.handle(
            "health/driver_dvl", health(1, "driver_dvl", state=1, status="no bottom lock", inputs=("dvl/velocity",)), 1
        )
        bridge.handle("health/mapper", health(1, "mapper", state=2, status="iSAM2 failed", last_error="boom"), 1)
        arr = bridge.diagnostics_message(5)
        by = {s.name: s for s in arr.status}
        assert by["oasis/ekf"].level == 0 and by["oasis/driver_dvl"].level == 1 and by["oasis/mapper"].level == 2
        assert by["oasis/driver_dvl"].message == "no bottom lock" and by["oasis/ekf"].hardware_id == cfg.vehicle.id
        values = {kv.key: kv.value for kv in by["oasis/mapper"].values}
        assert values["last_error"] == "boom" and "rate dvl/velocity Hz" in {
            kv.key for kv in by["oasis/driver_dvl"].values
        }
        assert {kv.key: kv.value for kv in by["oasis/ekf"].values}["processed"] == "7"
        later = bridge.diagnostics_message(6, now=time.monotonic() + 60)
        assert {s.level for s in later.status} == {3} and all("no health" in s.message for s in later.status)
        m.decode(m.encode(arr, DIAGNOSTICS_TYPE), DIAGNOSTICS_TYPE)  # a valid CDR DiagnosticArray
    finally:
        bridge.close()


async def _collect(port: int, topics: list[str], feed, seconds: float = 15.0) -> tuple[dict, dict[str, list[bytes]]]:
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        channels: dict[str, dict] = {}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not set(topics) <= set(channels):
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        subs = {i + 1: t for i, t in enumerate(topics)}
        await ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()],
                }
            )
        )
        got: dict[str, list[bytes]] = {t: [] for t in topics}
        end = time.monotonic() + seconds
        while time.monotonic() < end and not all(got.values()):
            feed()
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            if isinstance(frame, bytes) and frame[0] == 0x01:
                sub_id, _ = struct.unpack_from("<IQ", frame, 1)
                got[subs[sub_id]].append(frame[13:])
        return channels, got


def test_a_client_gets_diagnostics_and_the_location_fix():
    cfg = OasisConfig()
    cfg.output.origin_lat_deg, cfg.output.origin_lon_deg, cfg.output.origin_alt_m = 43.1, 5.9, 0.0
    bridge = FoxgloveBridge(cfg, "127.0.0.1", 0)

    def feed() -> None:
        now = time.time_ns()
        bridge.handle("health/ekf", health(now, "ekf"), now)
        bridge.handle("nav/corrected", _odometry(now, (100.0, -50.0, 5.0), 0.2, 0.3), now)
        bridge.tick(now)

    try:
        channels, got = asyncio.run(_collect(bridge.port, ["/diagnostics", "/location"], feed))
    finally:
        bridge.close()
    assert got["/diagnostics"] and got["/location"], {k: len(v) for k, v in got.items()}
    assert channels["/diagnostics"]["schemaName"] == DIAGNOSTICS_TYPE and channels["/diagnostics"]["encoding"] == "cdr"
    arr = m.decode(got["/diagnostics"][-1], DIAGNOSTICS_TYPE)
    assert [s.name for s in arr.status] == ["oasis/ekf"]
    fix = protobuf_class(channels["/location"]).FromString(got["/location"][-1])
    lat, lon, alt = ned_to_geodetic(43.1, 5.9, 0.0, (100.0, -50.0, 5.0))
    assert (fix.latitude, fix.longitude, fix.altitude) == pytest.approx((lat, lon, alt))
    assert fix.latitude > 43.1 and fix.longitude < 5.9 and alt == -5.0
    cov = np.array(fix.position_covariance).reshape(3, 3)
    assert cov[0, 0] == pytest.approx(0.3**2) and cov[1, 1] == pytest.approx(0.3**2)  # east, north (m^2)
    assert not math.isnan(cov[2, 2])

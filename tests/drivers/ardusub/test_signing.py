"""MAVLink 2 signing (drivers/ardusub/signing.py) against the simulator's ArduSub emulator, real MAVLink bytes:
signed both ways with one key; unsigned or wrongly signed input rejected and counted on each side; ArduPilot's
channel 0 accepting unsigned input anyway; provisioning with ``oasis autopilot signing``."""

from __future__ import annotations

import os
import re
import stat
import time

import pytest

from drivers.ardusub import signing
from drivers.ardusub.driver import TelemetryPublisher
from drivers.ardusub.link import ArduSubLink
from onboard.bus.session import free_tcp_port
from onboard.cli.main import main
from onboard.clock import WallClock
from onboard.config import OasisConfig
from onboard.harness.sim.core import Simulation
from onboard.harness.sim.emulators.ardusub import ArduSubEmulator
from onboard.harness.sim.emulators.base import SimClock
from onboard.harness.sim.scenario import load_scenario
from tests.drivers.ardusub.test_link import fast_config, wait_until

KEY = bytes(range(32))
OTHER = bytes(range(100, 132))


@pytest.fixture(scope="module")
def sim():
    return Simulation(
        load_scenario(
            "run3",
            [
                "camera.width=160",
                "camera.height=120",
                "camera.fx=95.35",
                "camera.fy=96.025",
                "camera.cx=80.0",
                "camera.cy=60.0",
            ],
        )
    )


def key_file(tmp_path, key: bytes):
    path = tmp_path / "mavlink.key"
    path.write_bytes(key)
    path.chmod(0o600)
    return str(path)


class Pair:
    def __init__(
        self,
        sim,
        tmp_path,
        *,
        oasis_key: bytes | None,
        ardusub_key: bytes | None,
        channel0: bool = False,
        accept_unsigned: bool = False,
    ) -> None:
        port = free_tcp_port()
        self.emu = ArduSubEmulator(
            sim, SimClock(), endpoint=f"udpout:127.0.0.1:{port}", signing_key=ardusub_key, channel0=channel0
        )
        cfg = fast_config(
            f"udpin:127.0.0.1:{port}",
            signing_key_file=key_file(tmp_path, oasis_key) if oasis_key else "",
            signing_accept_unsigned=accept_unsigned,
        )
        self.link = ArduSubLink(cfg, WallClock())

    def __enter__(self) -> Pair:
        self.link.start()
        self.emu.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.link.stop()
        self.emu.stop()

    def link_counters(self) -> dict[str, int]:
        return signing.counters(self.link._conn) if self.link._conn is not None else {}

    def heartbeats_at_ardusub(self) -> int:
        return sum(1 for r in self.emu.received("HEARTBEAT") if r.src_component == self.link.config.source_component)


def test_one_key_both_ways_signs_and_verifies(sim, tmp_path):
    with Pair(sim, tmp_path, oasis_key=KEY, ardusub_key=KEY) as p:
        assert wait_until(lambda: p.link.connected and p.heartbeats_at_ardusub() >= 3, 20.0)
        assert wait_until(lambda: p.link_counters().get("good", 0) >= 3)
        assert p.link_counters()["rejected"] == 0 and p.link_counters()["bad"] == 0
        assert p.emu.signing_counters()["good"] >= 3 and p.emu.signing_counters()["rejected"] == 0


@pytest.mark.parametrize("ardusub_key", [None, OTHER], ids=["unsigned", "wrong-key"])
def test_unsigned_or_wrongly_signed_autopilot_input_is_rejected_and_counted(sim, tmp_path, ardusub_key):
    with Pair(sim, tmp_path, oasis_key=KEY, ardusub_key=ardusub_key) as p:
        assert wait_until(lambda: p.link_counters().get("rejected", 0) >= 20, 20.0), p.link_counters()
        assert not p.link.connected, "a heartbeat that failed the signature check was taken"
        assert p.link.counters.by_type.get("HEARTBEAT", 0) == 0 and p.link.counters.by_type.get("ATTITUDE", 0) == 0
        if ardusub_key is not None:
            assert p.link_counters()["bad"] >= 20
        status = TelemetryPublisher(OasisConfig(), p.link, lambda *_: None).health_message(time.time_ns()).status
        assert re.search(r"signing 0 good [1-9]\d* rejected", status), status  # the pilot's view: health/driver_ardusub


def test_accept_unsigned_keeps_signing_what_is_sent(sim, tmp_path):
    with Pair(sim, tmp_path, oasis_key=KEY, ardusub_key=None, accept_unsigned=True) as p:
        assert wait_until(lambda: p.link.connected, 20.0)
        assert wait_until(lambda: p.link_counters().get("unsigned", 0) >= 3)


def test_a_keyed_ardusub_rejects_unsigned_senders_except_on_channel_0(sim, tmp_path):
    with Pair(sim, tmp_path, oasis_key=None, ardusub_key=KEY) as p:  # SERIAL1+ : enforced
        assert wait_until(lambda: p.emu.signing_counters().get("rejected", 0) >= 5, 20.0)
        assert p.heartbeats_at_ardusub() == 0
    with Pair(sim, tmp_path, oasis_key=None, ardusub_key=KEY, channel0=True) as p:  # BlueOS' router / USB
        assert wait_until(lambda: p.heartbeats_at_ardusub() >= 3, 20.0)
        assert p.emu.signing_counters()["rejected"] == 0


def test_signing_off_on_both_sides_works_unchanged(sim, tmp_path):
    with Pair(sim, tmp_path, oasis_key=None, ardusub_key=None) as p:
        assert wait_until(lambda: p.link.connected and p.heartbeats_at_ardusub() >= 3, 20.0)
        assert p.link_counters() == {} and p.emu.signing_counters() == {}


def test_generate_and_provision_with_the_cli(sim, tmp_path, capsys):
    path = tmp_path / "keys" / "mavlink.key"
    assert main(["autopilot", "signing", "--generate", "--key-file", str(path)]) == 0
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and len(path.read_bytes()) == 32
    assert main(["autopilot", "signing", "--generate", "--key-file", str(path)]) == 2  # never overwritten silently
    port = free_tcp_port()
    emu = ArduSubEmulator(sim, SimClock(), endpoint=f"udpout:127.0.0.1:{port}")
    emu.start()
    try:
        rc = main(
            [
                "autopilot",
                "signing",
                "--provision",
                "--key-file",
                str(path),
                "--endpoint",
                f"udpin:127.0.0.1:{port}",
                "--timeout",
                "20",
            ]
        )
        assert rc == 0, capsys.readouterr()
        assert emu.signing_key == path.read_bytes()
        assert "signs with the key" in capsys.readouterr().out
    finally:
        emu.stop()


def test_key_file_must_be_private_and_32_bytes(tmp_path):
    path = tmp_path / "k"
    path.write_bytes(KEY)
    os.chmod(path, 0o644)
    with pytest.raises(signing.SigningKeyError, match="0600"):
        signing.load_key(path)
    path.chmod(0o600)
    assert signing.load_key(path) == KEY
    path.write_bytes(KEY[:16])
    with pytest.raises(signing.SigningKeyError, match="16 bytes"):
        signing.load_key(path)
    assert signing.signing_timestamp(1420070400 + 1.5) == 150_000

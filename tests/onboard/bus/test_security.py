"""Mutual TLS and access control on real Zenoh sessions over 127.0.0.1 (no multicast).

The router is built the way the supervisor builds it (``router_zenoh``), the vehicle's worker the
way a worker is (``worker_overrides`` applied to the config), and the topside the way
``oasis monitor`` builds its session (``topside_zenoh``).
"""

from __future__ import annotations

import dataclasses
import stat
import threading
import time

import numpy as np
import pytest
import zenoh

from onboard import config as config_mod
from onboard.bus import Bus
from onboard.bus.pki import create_pki
from onboard.bus.session import free_tcp_port, open_session, zenoh_config
from onboard.config import ConfigError, OasisConfig
from onboard.monitor.link import topside_zenoh
from onboard.service.supervisor import router_zenoh, worker_overrides
from tests.onboard.bus.sample_messages import sample


def wait_for(cond, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return create_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture()
def vehicle_cfg(pki) -> OasisConfig:
    port = free_tcp_port()
    return config_mod.from_dict(
        {
            "zenoh": {
                "mode": "peer",
                "listen": [f"tls/127.0.0.1:{port}"],
                "tls": True,
                "shared_memory": False,
                "ca_certificate": str(pki.ca_pem),
                "certificate": str(pki.vehicle_pem),
                "private_key": str(pki.vehicle_key),
            },
            "run": {"bus": "router"},
        }
    )


def topside_cfg(pki, vehicle: OasisConfig, **zenoh_overrides) -> OasisConfig:
    """The topside's own config file: topside identity, [monitor] connect = the vehicle's listen."""
    z = {
        "tls": True,
        "ca_certificate": str(pki.ca_pem),
        "certificate": str(pki.topside_pem),
        "private_key": str(pki.topside_key),
        **zenoh_overrides,
    }
    return config_mod.from_dict({"zenoh": z, "monitor": {"connect": list(vehicle.zenoh.listen)}})


def test_keys_are_private(pki):
    for key in (pki.directory / "ca.key", pki.vehicle_key, pki.topside_key):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
    with pytest.raises(FileExistsError):
        create_pki(pki.directory)


def test_plain_endpoint_with_tls_is_a_config_error(vehicle_cfg):
    plain = dataclasses.replace(vehicle_cfg.zenoh, listen=["tcp/127.0.0.1:7448"])
    with pytest.raises(ConfigError, match="tls/HOST:PORT"):
        zenoh_config(plain)
    missing = dataclasses.replace(vehicle_cfg.zenoh, private_key="/nonexistent/vehicle.key")
    with pytest.raises(ConfigError, match="oasis security init"):
        zenoh_config(missing)


def test_security_off_by_default_keeps_plain_tcp():
    cfg = OasisConfig()
    assert cfg.zenoh.tls is False
    zenoh_config(cfg.zenoh)  # no certificate files needed


def test_client_without_valid_certificate_cannot_connect(vehicle_cfg, pki, tmp_path):
    router = open_session(router_zenoh(vehicle_cfg.zenoh))
    try:
        ep = vehicle_cfg.zenoh.listen[0]
        # 1. TLS that trusts our CA but presents no certificate.
        zc = zenoh.Config()
        for k, v in (
            ("mode", '"client"'),
            ("connect/endpoints", f'["{ep}"]'),
            ("scouting/multicast/enabled", "false"),
            ("transport/link/tls", f'{{"root_ca_certificate": "{pki.ca_pem}"}}'),
        ):
            zc.insert_json5(k, v)
        with pytest.raises(zenoh.ZError):
            zenoh.open(zc)
        # 2. A certificate of the right name, signed by another CA.
        rogue = create_pki(tmp_path / "rogue")
        other = dataclasses.replace(
            vehicle_cfg.zenoh,
            mode="client",
            listen=[],
            connect=[ep],
            certificate=str(rogue.vehicle_pem),
            private_key=str(rogue.vehicle_key),
        )
        with pytest.raises(zenoh.ZError):
            open_session(other)
        # 3. Plain TCP to the TLS port.
        plain = dataclasses.replace(
            vehicle_cfg.zenoh, mode="client", listen=[], tls=False, connect=[ep.replace("tls/", "tcp/")]
        )
        with pytest.raises(zenoh.ZError):
            open_session(plain)
    finally:
        router.close()


def test_topside_receives_but_cannot_publish(vehicle_cfg, pki):
    router = Bus(open_session(router_zenoh(vehicle_cfg.zenoh)), vehicle_cfg.vehicle.id)
    # A worker: the vehicle's [zenoh] plus the supervisor's overrides (client of the router).
    worker_cfg = config_mod.from_dict(
        config_mod.apply_overrides({"zenoh": dataclasses.asdict(vehicle_cfg.zenoh)}, worker_overrides(vehicle_cfg))
    )
    assert worker_cfg.zenoh.mode == "client" and worker_cfg.zenoh.connect[0].startswith("tls/")
    top = topside_cfg(pki, vehicle_cfg)
    buses = [router]
    try:
        mapper = Bus.open(worker_cfg)
        output = Bus.open(worker_cfg)  # the autopilot output's process: the vehicle subscriber
        topside = Bus.open(top, zenoh_cfg=topside_zenoh(top))
        buses += [mapper, output, topside]
        at_output: list[float] = []
        at_topside: list[float] = []
        lock = threading.Lock()

        def tag(into):
            def cb(msg):
                with lock:
                    into.append(float(msg.pose.pose.position.x))

            return cb

        output.subscribe("nav/corrected", tag(at_output))
        topside.subscribe("nav/corrected", tag(at_topside))
        health_seen: list[str] = []
        router.subscribe("health/{component}", lambda m: health_seen.append(str(m.component)), component="*")
        pub_vehicle = mapper.publisher("nav/corrected")
        pub_forged = topside.publisher("nav/corrected")
        pub_forged_health = topside.publisher("health/{component}", component="mapper")
        pub_health = mapper.publisher("health/{component}", component="mapper")
        msg = sample("nav_msgs/msg/Odometry", np.random.default_rng(1))
        health = sample("oasis_msgs/msg/Health", np.random.default_rng(2))

        def send_round() -> None:
            msg.pose.pose.position.x = 1.0
            pub_vehicle.put(msg)
            msg.pose.pose.position.x = -666.0
            pub_forged.put(msg)
            health.component = "forged"
            pub_forged_health.put(health)
            health.component = "mapper"
            pub_health.put(health)

        def enough() -> bool:
            send_round()
            with lock:
                return at_output.count(1.0) >= 20 and at_topside.count(1.0) >= 20

        assert wait_for(enough), (at_output[-5:], at_topside[-5:])
        with lock:
            assert -666.0 not in at_output, "a topside publish reached the vehicle"
        assert "mapper" in health_seen and "forged" not in health_seen
        # keys outside oasis/** (the ROS 2 bridge's rmw_zenoh keys) follow the same rule
        ros_at_output: list[bytes] = []
        output.session.declare_subscriber(
            "0/chatter/**", lambda smp: ros_at_output.append(bytes(smp.payload.to_bytes()))
        )
        assert wait_for(
            lambda: (
                mapper.session.put("0/chatter/x", b"vehicle"),
                topside.session.put("0/chatter/x", b"forged"),
                ros_at_output.count(b"vehicle") >= 5,
            )[-1]
        )
        assert b"forged" not in ros_at_output
    finally:
        for b in reversed(buses):
            b.close()


def test_security_init_cli_writes_the_set_and_prints_the_topside_lines(tmp_path, capsys):
    from onboard.cli.main import main

    assert main(["security", "init", "--dir", str(tmp_path / "pki"), "--address", "10.1.2.3"]) == 0
    out = capsys.readouterr().out
    assert "tls = true" in out and "topside.key" in out and 'connect = ["tls/192.168.2.2:7448"]' in out
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((tmp_path / "pki" / "vehicle.pem").read_bytes())
    ips = {
        str(ip)
        for ip in cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value.get_values_for_type(
            x509.IPAddress
        )
    }
    assert {"10.1.2.3", "127.0.0.1", "192.168.2.2"} <= ips
    assert main(["security", "init", "--dir", str(tmp_path / "pki")]) == 1  # never replaced silently

"""Sonar discovery is pinned: once an address is chosen (configured, or the first valid status), status from any
other address is ignored and counted, and a second sonar answering is warned about once."""

from __future__ import annotations

import logging

from drivers.oculus import protocol as P
from drivers.oculus.driver import StatusListener


def status_from(ip: str) -> bytes:
    return P.encode_status(device_id=7, part_number=1032, ip_address=ip)


def test_first_valid_status_pins_the_sonar_and_a_second_one_is_warned_about(caplog):
    listener = StatusListener(52102)
    assert listener.handle(b"garbage", "10.0.0.9") is None  # invalid datagrams pin nothing
    assert listener.handle(status_from("10.0.0.5"), "10.0.0.5") is not None
    with caplog.at_level(logging.WARNING, logger="oasis"):
        for _ in range(3):
            assert listener.handle(status_from("10.0.0.6"), "10.0.0.6") is None
    assert listener.source_address == "10.0.0.5" and listener.latest.ip_address == "10.0.0.5"
    assert listener.counters.status_ignored == 3
    assert caplog.text.count("second sonar answers from 10.0.0.6") == 1


def test_a_configured_address_ignores_everyone_else_even_first():
    listener = StatusListener(52102, expect_address="192.168.2.42")
    assert listener.handle(status_from("192.168.2.66"), "192.168.2.66") is None
    assert not listener.found.is_set() and listener.counters.status_ignored == 1
    assert listener.handle(status_from("192.168.2.42"), "192.168.2.42") is not None
    assert listener.found.is_set() and listener.source_address == "192.168.2.42"

"""`oasis bench fuzz` at CI scale: 1,000 generated inputs into every wire parser, none raising outside its contract."""

from __future__ import annotations

import random

from onboard.harness.bench import fuzz


def test_every_parser_survives_a_thousand_generated_inputs():
    results = fuzz.run_all(1000, seed=7)
    names = {r.name for r in results}
    assert {
        "oculus framer",
        "oculus ping",
        "a50 json stream",
        "pd0",
        "pd6 stream",
        "mavlink ingest",
        "cdr decode",
        "config toml",
    } <= names
    for r in results:
        assert r.inputs == 1000, r.name
        assert not r.unhandled, f"{r.name}: {dict(r.unhandled)} e.g. {r.examples}"
    by_name = {r.name: r for r in results}
    # the mutations reach the parsers' error paths, not only their happy path
    assert by_name["oculus ping"].handled > 100 and by_name["config toml"].handled > 100


def test_an_exception_outside_the_contract_is_reported_with_a_reproducer():
    def fragile(data: bytes, _rng: random.Random) -> None:
        if len(data) > 3 and data[0] == 0x7F:
            raise TypeError("boom")
        if len(data) < 2:
            raise ValueError("short")

    target = fuzz.Target("fragile", [b"\x7f\x7f\x00\x01\x02"], fragile, (ValueError,))
    r = fuzz.fuzz(target, 500, seed=3)
    assert r.handled > 0 and sum(r.unhandled.values()) > 0
    key = next(iter(r.unhandled))
    assert key.startswith("TypeError") and r.examples[key].startswith("7f")

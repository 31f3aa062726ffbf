"""Property: no byte sequence crashes the link's parse loop, and valid frames after garbage still decode."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.ardusub import mav as mavmod
from drivers.ardusub.link import ArduSubLink
from onboard.clock import ManualClock
from onboard.config import AutopilotConfig

ml = mavmod.mavlink


class BytesPort(mavmod.mavutil.mavfile):
    """A pymavlink connection whose transport is a list of byte chunks (like UDP datagrams or serial reads)."""

    def __init__(self, chunks: list[bytes]) -> None:
        self.chunks = list(chunks)
        super().__init__(None, "bytes", source_system=1, source_component=197)

    def recv(self, n: int | None = None) -> bytes:
        return self.chunks.pop(0) if self.chunks else b""

    def select(self, timeout: float) -> bool:
        return bool(self.chunks)

    def close(self) -> None:
        self.chunks = []


def _frames(n: int) -> bytes:
    mav = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = ml.MAVLink_heartbeat_message(ml.MAV_TYPE_SUBMARINE, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
    return b"".join(hb.pack(mav) for _ in range(n))


VALID = _frames(20)  # 420 bytes: more than the longest frame (280) a corrupt header can swallow

# garbage biased toward MAVLink-looking bytes: magic markers, v1/v2 headers, truncated frames
_magic = st.sampled_from([b"\xfd", b"\xfe", b"\xfd\xff", b"\xfd\x09\x01\x00", b"\xfe\x09\x00\x01\x01\x00"])
_chunk = st.one_of(
    st.binary(max_size=300),
    _magic,
    st.builds(lambda a, b: a + b, _magic, st.binary(max_size=64)),
    st.just(VALID[:37]),
    st.just(VALID[5:60]),
)


def _link() -> ArduSubLink:
    return ArduSubLink(AutopilotConfig(), ManualClock(1))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_chunk, max_size=12))
def test_garbage_never_crashes_the_parse_loop(chunks: list[bytes]) -> None:
    link = _link()
    port = BytesPort(chunks + [VALID])
    for _ in range(200):
        n = link.pump(port)
        assert n >= 0
        if not port.chunks and n == 0:
            break
    c = link.counters
    assert c.parse_failures == 0 and c.transport_failures == 0
    assert c.by_type["HEARTBEAT"] >= 1, "valid frames after the garbage were lost"
    assert c.received + c.bad_data + c.unknown + c.own_echo >= c.by_type["HEARTBEAT"]


@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=1, max_size=2000))
def test_one_long_burst_of_noise(noise: bytes) -> None:
    link = _link()
    port = BytesPort([noise[i : i + 64] for i in range(0, len(noise), 64)] + [VALID])
    while link.pump(port) > 0 or port.chunks:
        pass
    assert link.counters.by_type["HEARTBEAT"] >= 1


def test_bad_crc_and_unknown_ids_are_counted() -> None:
    link = _link()
    frame = bytearray(_frames(1))
    frame[-1] ^= 0xFF  # break the CRC
    unknown = bytearray(b"\xfd\x01\x00\x00\x07\x01\x01") + (60000).to_bytes(3, "little") + b"\x00\x00\x00"
    port = BytesPort([bytes(frame), bytes(unknown), VALID])
    while link.pump(port) > 0 or port.chunks:
        pass
    assert link.counters.bad_data >= 1
    assert link.counters.unknown + link.counters.bad_data >= 2
    assert link.counters.by_type["HEARTBEAT"] >= 19

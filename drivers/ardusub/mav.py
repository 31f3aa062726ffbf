"""pymavlink, loaded the one right way for OASIS: MAVLink 2 framing, ardupilotmega dialect.

``MAVLINK20=1`` must be in the environment before pymavlink picks its generated module, or the
v1 module is used and extension fields (covariances, reset counters) do not exist
(dependencies.md 2c). Import pymavlink through this module only.
"""

from __future__ import annotations

import ipaddress
import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

DIALECT = "ardupilotmega"
mavutil.set_dialect(DIALECT)
#: the generated ardupilotmega MAVLink 2 module: message classes and enums
mavlink = mavutil.mavlink

SCHEMES = ("udpin", "udpout", "tcp", "tcpin", "serial")


def scheme_of(endpoint: str) -> str:
    """``udpin``/``udpout``/``tcp``/``tcpin`` from the prefix; anything else is a serial device."""
    head = endpoint.split(":", 1)[0]
    return head if head in SCHEMES[:-1] else "serial"


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_connection(endpoint: str, source_system: int, source_component: int) -> mavutil.mavfile:
    """Open a pymavlink connection that identifies as ``source_system``/``source_component``.

    endpoint: ``udpin:HOST:PORT`` (we listen; the router sends to us), ``udpout:HOST:PORT``
    (we send first), ``tcp:HOST:PORT``, ``tcpin:HOST:PORT`` or a serial device
    (``/dev/ttyACM0`` or ``/dev/ttyACM0,115200``). A udpout socket aimed at a loopback address is
    bound to 127.0.0.1 so it never listens on other interfaces.
    """
    if source_system == 255:
        raise ValueError("source_system 255 is the GCS id; the companion must not impersonate the pilot")
    kind = scheme_of(endpoint)
    if kind == "serial":
        device, _, baud = endpoint.partition(",")
        conn = mavutil.mavlink_connection(
            device,
            baud=int(baud or 115200),
            source_system=source_system,
            source_component=source_component,
            dialect=DIALECT,
        )
    else:
        conn = mavutil.mavlink_connection(
            endpoint,
            source_system=source_system,
            source_component=source_component,
            dialect=DIALECT,
            retries=0,
            reconnect_delay=0.2,
        )
    if kind == "udpout":
        host = endpoint.split(":")[1]
        if _is_loopback(host):
            conn.port.bind(("127.0.0.1", 0))
    if kind in ("tcp", "tcpin"):
        # pymavlink's TCP socket reports EOF by trying a reconnect of its own (and printing);
        # we want to see it and reopen with our own backoff.
        def closed(*_: object) -> None:
            raise ConnectionError(f"{endpoint}: connection closed by peer")

        conn.handle_eof = closed
        conn.handle_disconnect = closed
    return conn


def version_tuple(flight_sw_version: int) -> tuple[int, int, int, int]:
    """(major, minor, patch, firmware type) from AUTOPILOT_VERSION.flight_sw_version (one byte each, MSB first)."""
    v = int(flight_sw_version) & 0xFFFFFFFF
    return (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF


FIRMWARE_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}


def capability_names(capabilities: int) -> list[str]:
    """Names of the MAV_PROTOCOL_CAPABILITY bits set in AUTOPILOT_VERSION.capabilities."""
    out = []
    for name in dir(mavlink):
        if name.startswith("MAV_PROTOCOL_CAPABILITY_") and not name.endswith("ENUM_END"):
            bit = getattr(mavlink, name)
            if isinstance(bit, int) and bit and capabilities & bit:
                out.append(name[len("MAV_PROTOCOL_CAPABILITY_") :])
    return sorted(out)


STATUSTEXT_LEN = 50  # characters in one STATUSTEXT.text
STATUSTEXT_MAX_CHUNKS = 4  # longer texts are cut (with a "~") after this many chunks


def statustext_messages(severity: int, text: str, text_id: int) -> list:
    """STATUSTEXT message objects for ``text`` (ASCII, whitespace folded).

    A text of at most 50 characters is one message with ``id = 0`` ("the only chunk", MAVLink
    common.xml). A longer one is split into 50-character chunks sharing ``id = text_id`` (1..65535)
    with ``chunk_seq`` 0, 1, ...; a receiver takes a NUL in the text as the last chunk, so a text
    that fills its last chunk exactly gets one more, empty, chunk. At most
    :data:`STATUSTEXT_MAX_CHUNKS` chunks.
    """
    flat = " ".join(str(text).split()).encode("ascii", "replace")
    if len(flat) <= STATUSTEXT_LEN:
        return [mavlink.MAVLink_statustext_message(int(severity), flat, 0, 0)]
    limit = STATUSTEXT_LEN * STATUSTEXT_MAX_CHUNKS - 1
    if len(flat) > limit:
        flat = flat[: limit - 1] + b"~"
    chunks = [flat[i : i + STATUSTEXT_LEN] for i in range(0, len(flat), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    tid = (int(text_id) - 1) % 0xFFFF + 1
    return [mavlink.MAVLink_statustext_message(int(severity), c, tid, seq) for seq, c in enumerate(chunks)]

"""MAVLink 2 message signing on the ArduSub link (``[autopilot] signing_key_file``).

With a key every frame we send is signed (HMAC-SHA-256 over the frame, a 48-bit timestamp and
the link id; pymavlink's ``setup_signing``), and input that is unsigned or badly signed is
rejected before it reaches the link -- pymavlink returns it as ``BAD_DATA`` ("Invalid
signature"), and ``mav.signing.reject_count`` / ``badsig_count`` count it (:func:`counters`).
``[autopilot] signing_accept_unsigned`` keeps the key for sending but accepts unsigned input
(a transition while the autopilot has no key yet).

The key file holds the 32 raw key bytes, mode 0600 and owned by the service user
(:func:`create_key_file`; ``oasis autopilot signing --generate``). ArduSub learns the same key
from SETUP_SIGNING (:func:`provision`; ``oasis autopilot signing --provision``) and keeps it in
its storage, not in a parameter.

What it protects on a BlueOS vehicle (ArduPilot libraries/GCS_MAVLink/GCS_Signing.cpp): once a
key is loaded, ArduSub signs on every MAVLink channel, but its ``accept_unsigned_callback``
accepts unsigned frames on channel 0 always ("assumed to be secure channel", USB) and
RADIO_STATUS/RADIO on any channel. BlueOS starts ArduSub with SERIAL0 = a UDP port of
mavlink-router, so everything the router forwards (QGroundControl, extensions, OASIS) arrives
on channel 0 and unsigned frames are still accepted by ArduSub. Signing therefore protects
OASIS's own input (no one on the tether can feed it forged ATTITUDE/IMU/TIMESYNC, and replays
are refused) and lets a signing-aware router or ArduSub on a non-zero channel (a direct
serial/UDP link from the companion on SERIAL1+) verify that a VISION_POSITION_ESTIMATE came
from OASIS; it does not stop an unsigned sender that reaches ArduSub through BlueOS' router.
"""

from __future__ import annotations

import os
import stat
import time
from pathlib import Path
from typing import Any

from drivers.ardusub.mav import mavlink

KEY_BYTES = 32
_EPOCH_2015 = 1420070400  # MAVLink signing timestamps count 10 us units from 2015-01-01 UTC
# Frames ArduPilot accepts unsigned on every channel (radios that cannot sign); we accept them too.
ACCEPTED_UNSIGNED = ("RADIO_STATUS", "RADIO")


class SigningKeyError(ValueError):
    """The key file is missing, of the wrong size, or readable by others."""


def create_key_file(path: str | os.PathLike, *, force: bool = False) -> bytes:
    """Write 32 random bytes to ``path`` with mode 0600 and return them."""
    p = Path(path)
    if p.exists() and not force:
        raise FileExistsError(f"{p} exists (--force replaces it; ArduSub then needs the new key)")
    p.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    key = os.urandom(KEY_BYTES)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key)
    os.chmod(p, 0o600)
    return key


def load_key(path: str | os.PathLike) -> bytes:
    """The 32-byte key in ``path``; refuses a file others may read (group/other permission bits)."""
    p = Path(path)
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(
            f"signing key {p}: {exc.strerror or exc} (create one: oasis autopilot signing --generate)"
        ) from None
    if stat.S_IMODE(st.st_mode) & 0o077:
        raise SigningKeyError(f"signing key {p} has mode {stat.S_IMODE(st.st_mode):o}; it must be 0600 (chmod 600 {p})")
    if len(data) != KEY_BYTES:
        raise SigningKeyError(f"signing key {p} holds {len(data)} bytes; a MAVLink 2 key is {KEY_BYTES}")
    return data


def signing_timestamp(now_s: float | None = None) -> int:
    """The MAVLink signing timestamp for ``now_s`` (Unix seconds): 10 us units since 2015-01-01."""
    now = time.time() if now_s is None else now_s
    return max(0, int((now - _EPOCH_2015) * 100_000))


def enable(conn: Any, key: bytes, *, accept_unsigned: bool = False, link_id: int = 0) -> None:
    """Sign everything ``conn`` sends with ``key`` and reject (and count) unsigned or badly signed input.

    Unsigned RADIO_STATUS/RADIO frames are accepted, as ArduPilot does; with
    ``accept_unsigned`` every unsigned frame is (it is still counted as ``unsigned_count``).
    """
    names = {getattr(mavlink, f"MAVLINK_MSG_ID_{n}") for n in ACCEPTED_UNSIGNED}

    def allow_unsigned(_mav: Any, msg_id: int) -> bool:
        return accept_unsigned or msg_id in names

    conn.setup_signing(
        key,
        sign_outgoing=True,
        allow_unsigned_callback=allow_unsigned,
        initial_timestamp=signing_timestamp(),
        link_id=link_id,
    )


def counters(conn: Any) -> dict[str, int]:
    """Signing counters of ``conn``: good and bad signatures, unsigned frames seen, frames rejected."""
    s = getattr(getattr(conn, "mav", None), "signing", None)
    if s is None or getattr(s, "secret_key", None) is None:
        return {}
    return {
        "good": int(s.goodsig_count),
        "bad": int(s.badsig_count),
        "unsigned": int(s.unsigned_count),
        "rejected": int(s.reject_count),
    }


def configure(conn: Any, key_file: str, accept_unsigned: bool) -> bool:
    """Enable signing on a freshly opened link when ``key_file`` is set; True if enabled."""
    if not key_file:
        return False
    try:
        enable(conn, load_key(key_file), accept_unsigned=accept_unsigned)
    except Exception:
        conn.close()  # the caller counts the failed open and retries; do not leak the socket
        raise
    return True


def provision(conn: Any, key: bytes, target_system: int, target_component: int = 1) -> int:
    """Send SETUP_SIGNING (id 256) with ``key`` to the autopilot; returns the initial timestamp sent.

    ArduSub stores the key and signs from then on; its next signed HEARTBEAT verifies the key
    (``counters(conn)["good"]`` grows once ``conn`` uses the same key).
    """
    ts = signing_timestamp()
    conn.mav.setup_signing_send(target_system, target_component, list(key), ts)
    return ts

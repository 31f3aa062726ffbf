"""Fuzzing at scale: generated inputs into every wire parser, inputs/s and unhandled exceptions each.

    oasis bench fuzz [--inputs 100000] [--only NAME,NAME] [--seed 1] [--data ../shared/data]

Each target is a parser as the running system calls it, with the errors its contract allows
(``handled``); anything else it raises is *unhandled* and printed with a reproducer (hex of the
first bytes). Inputs are mutations of valid seeds (bit flips, interesting values in 1/2/4-byte
fields, insertions, deletions, duplications, truncation, splices of two seeds) or random
bytes; seeds come from the package's own encoders and, when present, the real captures in
``../shared/data``. Stream parsers (framers, line splitters, the MAVLink link) get each input
in 1-4 random chunks. Nothing is asserted; the target is 0 unhandled.

Targets: Oculus framer, simple-ping decode, status decode; A50 JSON stream; PD0 framer + ensemble;
PD6 stream; MAVLink ingest (ArduSubLink.pump: pymavlink parse + the link's handling); CDR decode of
every registered stream type; the camera's JPEG decode (cv2.imdecode, what consumers of
camera/image run; the MJPEG multipart boundaries of an http:// camera source are parsed by
FFmpeg, not by OASIS); the config TOML (``config.load`` of a file).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from rosbags.serde import SerdeError

from drivers.ardusub import mav as mavmod
from drivers.ardusub.link import ArduSubLink
from drivers.dvl import a50, pd0, pd6
from drivers.oculus import protocol as oculus
from onboard import config as oc
from onboard.bus import types as msgs
from onboard.bus.streams import STREAMS
from onboard.clock import ManualClock
from onboard.harness.sim.emulators import oculus_wire as ow

# The modules a benchmark measures are imported inside the functions that run it: `oasis` builds every
# benchmark's parser at start-up (onboard/cli/bench_cmd.py), and importing the stack here would add seconds
# to every command.

HELP = "fuzz every wire parser with generated inputs (default 100000 each): inputs/s and unhandled exceptions"
DEFAULT_DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"
_INTERESTING = (0, 1, 0x7F, 0x80, 0xFF, 0x7FFF, 0x8000, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF)


@dataclass
class Target:
    """One parser: its seeds, how it is called, and the errors its contract allows."""

    name: str
    seeds: list[bytes]
    call: Callable[[bytes, random.Random], None]
    handled: tuple[type[BaseException], ...] = ()
    note: str = ""


@dataclass
class Result:
    name: str
    inputs: int = 0
    handled: int = 0
    seconds: float = 0.0
    slowest_s: float = 0.0
    unhandled: Counter = field(default_factory=Counter)
    examples: dict[str, str] = field(default_factory=dict)

    @property
    def rate(self) -> float:
        return self.inputs / self.seconds if self.seconds > 0 else 0.0


# --- mutation -----------------------------------------------------------------------------------


def mutate(rng: random.Random, seeds: list[bytes], max_len: int = 1 << 20) -> bytes:
    """One generated input: a seed with 1-4 mutations, a splice of two seeds, or random bytes."""
    r = rng.random()
    if r < 0.05 or not seeds:
        return rng.randbytes(rng.randrange(0, 512))
    data = bytearray(rng.choice(seeds))
    if r < 0.12 and len(seeds) > 1:
        other = rng.choice(seeds)
        data = data[: rng.randrange(len(data) + 1)] + other[rng.randrange(len(other) + 1) :]
    for _ in range(rng.randrange(1, 5)):
        n = len(data)
        op = rng.randrange(8)
        if op == 0 and n:  # bit flips
            for _ in range(rng.randrange(1, 9)):
                i = rng.randrange(n)
                data[i] ^= 1 << rng.randrange(8)
        elif op == 1 and n:  # an interesting value in a 1/2/4-byte field
            width = rng.choice((1, 2, 4))
            if n >= width:
                i = rng.randrange(n - width + 1)
                v = rng.choice(_INTERESTING) & ((1 << (8 * width)) - 1)
                data[i : i + width] = v.to_bytes(width, rng.choice(("little", "big")))
        elif op == 2:  # insert random bytes
            i = rng.randrange(n + 1)
            data[i:i] = rng.randbytes(rng.randrange(1, 32))
        elif op == 3 and n:  # delete a range
            i = rng.randrange(n)
            del data[i : i + rng.randrange(1, 64)]
        elif op == 4 and n:  # duplicate a range
            i = rng.randrange(n)
            data[i:i] = data[i : i + rng.randrange(1, 64)]
        elif op == 5 and n:  # truncate
            del data[rng.randrange(n) :]
        elif op == 6 and n:  # overwrite a run with one byte value
            i = rng.randrange(n)
            data[i : i + rng.randrange(1, 16)] = bytes([rng.choice((0, 0xFF, 0x7F, 0x20))]) * rng.randrange(1, 16)
        elif op == 7 and n:  # random bytes in place
            i = rng.randrange(n)
            k = min(rng.randrange(1, 16), n - i)
            data[i : i + k] = rng.randbytes(k)
    return bytes(data[:max_len])


def chunks(data: bytes, rng: random.Random) -> Iterator[bytes]:
    """``data`` in 1-4 pieces, as a socket or serial port may deliver it."""
    cuts = sorted(rng.randrange(len(data) + 1) for _ in range(rng.randrange(0, 4)))
    prev = 0
    for c in [*cuts, len(data)]:
        yield data[prev:c]
        prev = c


# --- seeds ----------------------------------------------------------------------------------------


def _oculus_pings() -> list[bytes]:
    out = []
    for version, bits, gains in ((1, 8, False), (2, 8, True), (2, 16, False)):
        fire = ow.FireRequest(
            version=version,
            master_mode=1,
            ping_rate=0,
            network_speed=255,
            gamma=127,
            flags=0x01 | (0x04 if gains else 0) | (0x02 if bits == 16 else 0),
            range_value=5.0,
            gain_percent=50.0,
            speed_of_sound=0.0,
            salinity=0.0,
        )
        info = ow.PingInfo(
            ping_id=7,
            frequency_hz=750e3,
            temperature_c=20.0,
            pressure_bar=1.0,
            speed_of_sound_used=1500.0,
            ping_start_time_s=1.0,
            range_resolution_m=0.05,
        )
        n_r, n_b = 40, 16
        image = (np.arange(n_r * n_b) % 251).astype(np.uint16 if bits == 16 else np.uint8).reshape(n_r, n_b)
        rows = np.full(n_r, 1.0, np.float64) if gains else None
        out.append(
            ow.simple_ping_result(
                fire,
                info,
                np.linspace(-6500, 6500, n_b).astype(np.int16),
                image,
                rows,
                src_device=7,
                echo_gain=50.0,
                echo_range=5.0,
            )
        )
    return out


def _real(data_dir: Path, *parts: str) -> bytes | None:
    p = data_dir.joinpath(*parts)
    try:
        return p.read_bytes()
    except OSError:
        return None


def _pd0_seeds(data_dir: Path) -> list[bytes]:
    raw = _real(data_dir, "pd0_teledyne_dolfyn", "vmdas02_os.ENR") or b""
    framer = pd0.Pd0Framer()
    ens = [e for e, _t in framer.feed(raw[:200_000])][:20]
    raw2 = _real(data_dir, "pd0_teledyne_dolfyn", "RDI_test01.000") or b""
    ens += [e for e, _t in pd0.Pd0Framer().feed(raw2)][:5]
    return ens or [b"\x7f\x7f" + bytes(64)]


def _a50_seeds() -> list[bytes]:
    vel = {
        "time": 106.39,
        "vx": -3.7e-05,
        "vy": 5.7e-05,
        "vz": 2.5e-05,
        "fom": 0.00016,
        "covariance": [[2.4e-08, -3.4e-09, -1.7e-09], [-3.4e-09, 1.5e-08, 4.0e-10], [-1.7e-09, 4.0e-10, 1.6e-09]],
        "altitude": 0.495,
        "velocity_valid": True,
        "status": 0,
        "format": "json_v3.1",
        "type": "velocity",
        "transducers": [
            {"id": i, "velocity": 1e-4, "distance": 0.55, "rssi": -30.5, "nsd": -88.7, "beam_valid": True}
            for i in range(4)
        ],
        "time_of_validity": 1638191471563017,
        "time_of_transmission": 1638191471752336,
    }
    dr = {
        "ts": 49056.809,
        "x": 12.53,
        "y": -3.2,
        "z": 1.2,
        "std": 0.4,
        "roll": 0.1,
        "pitch": 1.2,
        "yaw": 93.1,
        "type": "position_local",
        "status": 0,
        "format": "json_v3.1",
    }
    resp = {
        "response_to": "get_config",
        "success": True,
        "error_message": "",
        "format": "json_v3.1",
        "type": "response",
        "result": {"speed_of_sound": 1475.0, "acoustic_enabled": True},
    }
    import json

    return [(json.dumps(o) + "\n").encode() for o in (vel, dr, resp)]


PD6_BLOCK = (
    b":SA, +0.00, +0.00,  0.00\r\n:TS,22020812061800, 0.0, +0.0,   0.0,1475.0,  0\r\n"
    b":WI,    +0,    +0,    +0,    +0,V\r\n:BI,  +123,  -420, +2000,    +0,A\r\n"
    b":BS,  -420,  +123, +2000,A\r\n:BE,    +0,    +0,    +0,V\r\n"
    b":BD,       +0.00,       +0.00,       +0.00,   5.32,  0.00\r\n"
)


def _mavlink_seeds() -> list[bytes]:
    ml = mavmod.mavlink
    mav = ml.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = [
        ml.MAVLink_heartbeat_message(ml.MAV_TYPE_SUBMARINE, ml.MAV_AUTOPILOT_ARDUPILOTMEGA, 0x81, 19, 4, 3),
        ml.MAVLink_attitude_message(1000, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03),
        ml.MAVLink_raw_imu_message(1_000_000, 10, -5, -1000, 1, 2, 3, 100, 200, 300, 0, 20),
        ml.MAVLink_scaled_pressure2_message(1000, 1100.5, 0.1, 2100, 0),
        ml.MAVLink_timesync_message(0, 123456789),
        ml.MAVLink_statustext_message(6, b"EKF3 IMU0 origin set"),
        ml.MAVLink_command_ack_message(511, 0, 0, 0, 197, 1),
        ml.MAVLink_autopilot_version_message(0, 0x04050100 | 255, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, 0),
    ]
    out = [f.pack(mav) for f in frames]
    return [b"".join(out), *out]


def _sample_value(node: tuple, rng: np.random.Generator) -> object:
    kind, detail = node
    ts = msgs.typestore()
    if kind == 1:  # base type
        name = detail[0]
        if name == "string":
            return "abc"
        if name == "bool":
            return True
        if name.startswith("float"):
            return 1.5
        return 1
    if kind == 2:  # message
        return _sample_message(detail, rng)
    # 3: array (fixed length), 4: sequence
    (sub, count) = detail
    n = count if kind == 3 else 3
    if sub[0] == 1 and sub[1][0] != "string":
        name = sub[1][0]
        dtype = {"bool": np.bool_, "octet": np.uint8, "byte": np.uint8, "char": np.uint8}.get(name, name)
        return np.ones(n, dtype=np.dtype(dtype) if isinstance(dtype, str) else dtype)
    return [_sample_value(sub, rng) for _ in range(n)]
    _ = ts


def _sample_message(msgtype: str, rng: np.random.Generator) -> object:
    ts = msgs.typestore()
    _consts, fields = ts.fielddefs[msgtype]
    return ts.types[msgtype](**{name: _sample_value(node, rng) for name, node in fields})


def _cdr_seeds() -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(0)
    out = []
    for msgtype in sorted({s.msgtype for s in STREAMS.values()}):
        out.append((msgtype, msgs.encode(_sample_message(msgtype, rng), msgtype)))
    return out


def _toml_seeds() -> list[bytes]:
    text = oc.to_toml(oc.OasisConfig(), comments=False)
    sections = text.split("\n\n")
    return [s.encode() for s in sections[:40]] + [b'[vehicle]\nid = "rov"\n[zenoh]\nlisten = ["tcp/127.0.0.1:7448"]\n']


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """libjpeg and FFmpeg print a warning per corrupt image on fd 2; keep the bench output readable."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


# --- targets --------------------------------------------------------------------------------------


class _BytesPort(mavmod.mavutil.mavfile):
    """A pymavlink connection whose transport is a list of byte chunks."""

    def __init__(self, parts: list[bytes]) -> None:
        self.parts = parts
        super().__init__(None, "fuzz", source_system=1, source_component=197)

    def recv(self, n: int | None = None) -> bytes:
        return self.parts.pop(0) if self.parts else b""

    def select(self, timeout: float) -> bool:
        return bool(self.parts)

    def close(self) -> None:
        self.parts = []


class LinkParseFailure(Exception):
    """An exception inside pymavlink or the link's ingest that the link's catch-all swallowed."""


def targets(data_dir: Path, tmp: Path) -> list[Target]:
    """Every parser target, seeded."""
    pings = _oculus_pings()
    real = [r for r in (_real(data_dir, "oculus_liboculus_raw", n) for n in ("one_ping_8bit.raw",)) if r]
    status = [ow.status_message(ow.StatusInfo(device_id=7, part_number=1032))]

    def oculus_framer(data: bytes, rng: random.Random) -> None:
        framer = oculus.OculusFramer(max_payload=1 << 20)
        for part in chunks(data, rng):
            for frame in framer.feed(part):
                if frame.header.msg_id == oculus.MessageId.SIMPLE_PING_RESULT:
                    try:
                        oculus.decode_simple_ping(frame.data)
                    except oculus.ProtocolError:
                        pass

    def oculus_ping(data: bytes, _rng: random.Random) -> None:
        oculus.decode_simple_ping(data)

    def oculus_status(data: bytes, _rng: random.Random) -> None:
        oculus.decode_status(data)

    def a50_stream(data: bytes, rng: random.Random) -> None:
        s = a50.A50Stream(max_line=4096)
        for part in chunks(data, rng):
            s.feed(part)

    def a50_line(data: bytes, _rng: random.Random) -> None:
        a50.parse_line(data.strip())

    def pd0_parse(data: bytes, rng: random.Random) -> None:
        framer = pd0.Pd0Framer()
        for part in chunks(data, rng):
            for ens, _t in framer.feed(part):
                try:
                    e = pd0.parse_ensemble(ens)
                    pd0.bottom_track_solution(e)
                except pd0.Pd0Error:
                    pass
        pd0.parse_ensemble(data, verify_checksum=rng.random() < 0.5)

    def pd6_stream(data: bytes, rng: random.Random) -> None:
        s = pd6.Pd6Stream()
        for part in chunks(data, rng):
            for ens in s.feed(part):
                pd6.bottom_velocity(ens)

    link = ArduSubLink(oc.AutopilotConfig(), ManualClock(1))

    def mavlink_ingest(data: bytes, rng: random.Random) -> None:
        before = link.counters.parse_failures
        port = _BytesPort(list(chunks(data, rng)))
        for _ in range(64):
            if link.pump(port) < 0 or not port.parts:
                break
        link.pump(port)
        if link.counters.parse_failures != before:
            raise LinkParseFailure(link.counters.last_error)

    cdr = _cdr_seeds()
    by_seed = {payload: t for t, payload in cdr}
    types = [t for t, _p in cdr]

    def cdr_decode(data: bytes, rng: random.Random) -> None:
        msgs.decode(data, by_seed.get(data) or rng.choice(types))

    ok, jpg = cv2.imencode(".jpg", (np.arange(48 * 64 * 3) % 255).astype(np.uint8).reshape(48, 64, 3))

    def jpeg_decode(data: bytes, _rng: random.Random) -> None:
        cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)

    cfg_file = tmp / "fuzz.toml"

    def config_toml(data: bytes, _rng: random.Random) -> None:
        cfg_file.write_bytes(data)
        oc.load(cfg_file)

    cdr_errors = (SerdeError,)  # rosbags' error for malformed CDR
    return [
        Target("oculus framer", pings + real + status, oculus_framer, (), "never raises"),
        Target("oculus ping", pings + real, oculus_ping, (oculus.ProtocolError,)),
        Target("oculus status", status, oculus_status, (oculus.ProtocolError,)),
        Target("a50 json stream", _a50_seeds(), a50_stream, (), "never raises"),
        Target("a50 json line", _a50_seeds(), a50_line, (a50.A50Error,)),
        Target("pd0", _pd0_seeds(data_dir), pd0_parse, (pd0.Pd0Error,)),
        Target("pd6 stream", [PD6_BLOCK], pd6_stream, (), "never raises"),
        Target(
            "mavlink ingest", _mavlink_seeds(), mavlink_ingest, (), "pump never raises; a swallowed exception counts"
        ),
        Target(
            "cdr decode",
            [p for _t, p in cdr],
            cdr_decode,
            cdr_errors,
            f"{len(types)} stream types; the bus counts these as decode failures",
        ),
        Target("jpeg decode", [jpg.tobytes()] if ok else [], jpeg_decode, (cv2.error,)),
        Target("config toml", _toml_seeds(), config_toml, (oc.ConfigError,)),
    ]


def fuzz(target: Target, n: int, seed: int) -> Result:
    """Run ``n`` generated inputs through ``target``."""
    rng = random.Random(f"{seed}:{target.name}")
    res = Result(target.name)
    t_start = time.perf_counter()
    for _ in range(n):
        data = mutate(rng, target.seeds)
        t0 = time.perf_counter()
        try:
            target.call(data, rng)
        except target.handled:
            res.handled += 1
        except Exception as exc:  # noqa: BLE001 - this is what the fuzzer looks for
            where = exc.__traceback__
            while where is not None and where.tb_next is not None:
                where = where.tb_next
            loc = f"{Path(where.tb_frame.f_code.co_filename).name}:{where.tb_lineno}" if where else "?"
            key = f"{exc.__class__.__name__} at {loc}: {str(exc).splitlines()[0][:80] if str(exc) else ''}"
            res.unhandled[key] += 1
            res.examples.setdefault(key, data[:48].hex())
        res.slowest_s = max(res.slowest_s, time.perf_counter() - t0)
        res.inputs += 1
    res.seconds = time.perf_counter() - t_start
    return res


def run_all(n: int, *, only: list[str] | None = None, seed: int = 1, data_dir: Path = DEFAULT_DATA) -> list[Result]:
    with tempfile.TemporaryDirectory(prefix="oasis-fuzz-") as tmp, _quiet_stderr():
        import logging

        logging.disable(logging.CRITICAL)  # parsers log counted skips; millions of lines say nothing here
        try:
            return [fuzz(t, n, seed) for t in targets(data_dir, Path(tmp)) if not only or t.name in only]
        finally:
            logging.disable(logging.NOTSET)


def table(results: list[Result], n: int) -> str:
    lines = [
        "| parser | inputs | inputs/s | handled errors | unhandled | slowest input |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r.name} | {r.inputs} | {r.rate:,.0f} | {r.handled} | {sum(r.unhandled.values())} | "
            f"{r.slowest_s * 1e3:.1f} ms |"
        )
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--inputs", type=int, default=100_000, metavar="N", help="generated inputs per parser (default 100000)"
    )
    p.add_argument("--only", metavar="A,B", help="only these parsers (names as printed)")
    p.add_argument("--seed", type=int, default=1, help="random seed (a run is reproducible)")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="real captures used as extra seeds, if present")
    p.add_argument("--results", action="store_true", help="also write the table to docs/RESULTS.md (section fuzz)")


def run(args: argparse.Namespace) -> int:
    only = [s.strip() for s in args.only.split(",")] if args.only else None
    t0 = time.perf_counter()
    results = run_all(args.inputs, only=only, seed=args.seed, data_dir=args.data)
    text = table(results, args.inputs)
    print(text)
    for r in results:
        for key, count in r.unhandled.most_common(5):
            print(f"UNHANDLED {r.name}: {count} x {key}\n    input (first 48 bytes, hex): {r.examples[key]}")
    total = sum(sum(r.unhandled.values()) for r in results)
    load = "load average {:.1f} / {:.1f} / {:.1f} on {} CPUs".format(*os.getloadavg(), os.cpu_count() or 0)
    print(f"\n{sum(r.inputs for r in results)} inputs in {time.perf_counter() - t0:.0f} s; unhandled: {total}; {load}")
    if args.results:
        from onboard.harness.eval.results_doc import write_section

        write_section(
            Path("docs/RESULTS.md"),
            "fuzz",
            f"`oasis bench fuzz --inputs {args.inputs} --seed {args.seed}` (one process, single thread; "
            f"{load} at the end):\n\n" + text + f"\n\nUnhandled exceptions in total: {total}.\n",
        )
    return 0

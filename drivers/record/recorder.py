"""Record every registry stream of a vehicle to MCAP (``oasis record``).

The recorder subscribes to ``oasis/<vehicle>/**`` without decoding (``bus.subscribe_all(...,
decode=False)``), so payloads are written byte for byte as they travelled; admin keys
(``@lockstep/...``) are verbatim chunks and never match. A bounded queue (messages and bytes)
decouples Zenoh's thread from the writer thread; overflow is counted, never silent.

MCAP layout (onboard.bus.recording): topic ``/<stream>``, ``cdr`` messages with ``ros2msg``
schemas, ``log_time`` = the header stamp (measurement time, read straight from the CDR bytes),
``publish_time`` = the arrival time on the recorder's clock.

Crash safety: every ``fsync_interval_s`` (``[record]``, default 1 s) the writer closes its chunk,
flushes and fsyncs, so a killed recorder or a power cut loses at most that much (``synced``
counts what is on disk); :func:`recover` rebuilds such a truncated file and resynchronises past
a torn or corrupt chunk in the middle. Ctrl-C / SIGTERM finish the file properly.
"""

from __future__ import annotations

import logging
import os
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from onboard.bus import types as msgs
from onboard.bus.recording import CHANNEL_METADATA, RecordingIncomplete, RecordingReader, RecordingWriter
from onboard.bus.streams import KEY_ROOT, Stream, stream_of_key

log = logging.getLogger("oasis.record")
_STAMP_LE = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")
_RATE_WINDOW_S = 5.0


def registry_stream(name: str) -> Stream:
    """The registry entry of a concrete stream name (``health/mapper`` -> ``health/{component}``)."""
    found = stream_of_key(f"{KEY_ROOT}/_/{name}")
    if found is None:
        raise KeyError(f"{name!r} is not a registered stream")
    return found[0]


@cache
def _starts_with_header(msgtype: str) -> bool:
    fields = msgs.typestore().fielddefs.get(msgtype)
    if not fields:
        return False
    first = fields[1][0] if len(fields) > 1 and fields[1] else None
    if first is None:
        return False
    _name, (_kind, detail) = first
    return detail == "std_msgs/msg/Header" or (isinstance(detail, tuple) and detail[0] == "std_msgs/msg/Header")


def header_stamp_ns(payload: bytes, msgtype: str) -> int | None:
    """The ``header.stamp`` of a CDR payload without decoding it, or None (no header / too short).

    A ROS 2 CDR payload is a 4-byte encapsulation header (byte 1: 1 = little-endian) followed by
    the fields; a message starting with std_msgs/Header begins with stamp.sec (int32) and
    stamp.nanosec (uint32).
    """
    if len(payload) < 12 or not _starts_with_header(msgtype):
        return None
    st = _STAMP_LE if payload[1] & 1 else _STAMP_BE
    sec, nsec = st.unpack_from(payload, 4)
    if sec < 0 or nsec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nsec


@dataclass
class StreamStats:
    count: int = 0
    bytes: int = 0
    _recent: deque = field(default_factory=lambda: deque(maxlen=4096))

    def add(self, size: int, now: float) -> None:
        self.count += 1
        self.bytes += size
        self._recent.append(now)

    def rate(self, now: float) -> float:
        q = self._recent
        while q and q[0] < now - _RATE_WINDOW_S:
            q.popleft()
        if len(q) < 2:
            return float(len(q)) / _RATE_WINDOW_S
        return (len(q) - 1) / max(q[-1] - q[0], 1e-3) if now - q[-1] < 2.0 else len(q) / _RATE_WINDOW_S


def _human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    return f"{n:.1f} GB"


class Recorder:
    """Records ``bus``'s vehicle to ``path`` until :meth:`stop` (see module docstring)."""

    def __init__(
        self,
        bus: Any,
        path: str | Path,
        *,
        metadata: dict[str, str] | None = None,
        compression: str = "zstd",
        chunk_size: int = 1024 * 1024,
        fsync_interval_s: float = 1.0,
        max_queue: int = 20_000,
        max_queue_bytes: int = 256 * 1024 * 1024,
    ) -> None:
        self.bus = bus
        self.path = Path(path)
        self.writer = RecordingWriter(
            self.path, vehicle=bus.vehicle, metadata=metadata, compression=compression, chunk_size=chunk_size
        )
        self.fsync_interval_s = fsync_interval_s
        self.synced = 0  # messages known to be on disk (fsynced)
        self.stats: dict[str, StreamStats] = {}
        self.dropped = 0
        self.unstamped = 0
        self.written = 0
        self.max_queue_bytes = max_queue_bytes
        self._queue: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue(maxsize=max_queue)
        self._queued_bytes = 0
        self._lock = threading.Lock()
        self._sub: Any = None
        self._thread = threading.Thread(target=self._write_loop, name="oasis-recorder", daemon=True)
        self.started_s = time.monotonic()
        self._stopped = False

    def start(self) -> Recorder:
        self._thread.start()
        self._sub = self.bus.subscribe_all(self._on_sample, decode=False)
        self.started_s = time.monotonic()
        return self

    # Zenoh thread: keep it short
    def _on_sample(self, spec: Stream, name: str, payload: bytes) -> None:
        now = time.monotonic()
        size = len(payload)
        with self._lock:
            if self._queued_bytes + size > self.max_queue_bytes:
                self.dropped += 1
                return
            try:
                self._queue.put_nowait((name, payload, self.bus.clock.now_ns()))
            except queue.Full:
                self.dropped += 1
                return
            self._queued_bytes += size
            self.stats.setdefault(name, StreamStats()).add(size, now)

    def _write_loop(self) -> None:
        next_flush = time.monotonic() + self.fsync_interval_s
        while True:
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                item = False  # type: ignore[assignment]
            if item is None:
                break
            if item:
                name, payload, recv_ns = item
                with self._lock:
                    self._queued_bytes -= len(payload)
                self._write(name, payload, recv_ns)
            now = time.monotonic()
            if now >= next_flush:
                next_flush = now + self.fsync_interval_s
                written = self.written
                try:
                    self.writer.flush(fsync=True)
                    self.synced = written
                except OSError as exc:
                    log.error("record: flush/fsync failed: %s", exc)

    def _write(self, name: str, payload: bytes, recv_ns: int) -> None:
        try:
            msgtype = registry_stream(name).msgtype
        except KeyError:
            self.dropped += 1
            return
        stamp = header_stamp_ns(payload, msgtype)
        if not stamp:
            self.unstamped += 1
            stamp = recv_ns
        try:
            self.writer.write_raw(name, payload, stamp, publish_time_ns=recv_ns)
            self.written += 1
        except Exception as exc:  # disk full, ...: count and keep the loop alive
            self.dropped += 1
            log.error("record: writing %s failed: %s", name, exc)

    def stop(self) -> None:
        """Stop receiving, write what is queued, finish the MCAP (summary, index, footer)."""
        if self._stopped:
            return
        self._stopped = True
        if self._sub is not None:
            self._sub.close()
        self._queue.put(None)
        self._thread.join()
        self.writer.close()

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # status --------------------------------------------------------------------------------
    def status_line(self, width: int = 160) -> str:
        now = time.monotonic()
        with self._lock:
            items = sorted(self.stats.items())
            total_n = sum(s.count for _, s in items)
            total_b = sum(s.bytes for _, s in items)
            parts = [f"{name} {s.rate(now):.1f} Hz {_human_bytes(s.bytes)}" for name, s in items]
        head = f"REC {now - self.started_s:7.1f} s  {total_n} msgs  {_human_bytes(total_b)}"
        if self.dropped:
            head += f"  DROPPED {self.dropped}"
        line = head + ("  | " + " | ".join(parts) if parts else "  (waiting for messages)")
        return line if len(line) <= width else line[: max(10, width - 1)] + "~"


# --- recovering a recording cut short (power loss, kill -9) or damaged in the middle ----------------

_MAGIC = b"\x89MCAP0\r\n"
_RESYNC_OPCODES = (0x06, 0x0C, 0x09)  # chunk, metadata, attachment: what the writer puts between chunks


def _record_reader(opcode: int) -> Any:
    from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema

    return {
        0x03: Schema.read,
        0x04: Channel.read,
        0x05: Message.read,
        0x06: Chunk.read,
        0x09: Attachment.read,
        0x0C: Metadata.read,
        0x0F: DataEnd.read,
        0x02: Footer.read,
    }.get(opcode)


def _parse_record(buf: Any, pos: int, *, strict: bool) -> tuple[list[Any], int] | None:
    """The record at ``pos`` (a chunk broken up into its records) and its end, or None if invalid.

    Strict (while resynchronising): the record must fill its length exactly, and a chunk must
    carry a CRC that matches -- a random byte run passing both is vanishingly unlikely.
    Records the recovery does not copy (indexes, statistics, ...) parse as an empty list.
    """
    import io

    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Chunk, Message
    from mcap.stream_reader import breakup_chunk

    size = len(buf)
    if pos + 9 > size:
        return None
    opcode = buf[pos]
    length = int.from_bytes(buf[pos + 1 : pos + 9], "little")
    end = pos + 9 + length
    if end > size or not 0x01 <= opcode <= 0x0F:
        return None
    read = _record_reader(opcode)
    if read is None:
        return ([], end) if not strict else None
    stream = ReadDataStream(io.BytesIO(buf[pos + 9 : end]))
    try:
        rec = read(stream, length) if opcode == 0x05 else read(stream)
        if strict and stream.count != length:
            return None
        if isinstance(rec, Chunk):
            if strict and rec.uncompressed_crc == 0:
                return None
            return breakup_chunk(rec, validate_crc=True), end
        if isinstance(rec, Attachment) and strict and rec.crc == 0:
            return None
        if isinstance(rec, Message) and strict:
            return None
    except Exception:  # torn/corrupt bytes: EndOfFile, struct, zstd/lz4, CRC, unicode errors
        return None
    return [rec], end


def _resync(buf: Any, start: int) -> int | None:
    """The offset of the next valid chunk/metadata/attachment record after ``start``, or None."""
    size = len(buf)
    pos = start
    while pos < size:
        hits = [h for h in (buf.find(bytes([op]), pos, size) for op in _RESYNC_OPCODES) if h >= 0]
        if not hits:
            return None
        cand = min(hits)
        length = int.from_bytes(buf[cand + 1 : cand + 9], "little") if cand + 9 <= size else size
        if cand + 9 + length <= size and _parse_record(buf, cand, strict=True) is not None:
            return cand
        pos = cand + 1
    return None


def recover(broken: str | Path, out: str | Path) -> tuple[int, str]:
    """Copy every intact record of a truncated or damaged MCAP into a valid new file.

    Reads record by record; at a record that is cut off or corrupt (bad length, failed
    decompression, CRC mismatch) it scans forward for the next valid chunk (CRC-checked) and
    carries on, so damage in the middle loses only the damaged chunk. Channels whose Channel
    record was in a lost chunk are rebuilt from the writer's ``oasis.channel.<id>`` metadata.
    Returns (messages recovered, what happened).
    """
    import mmap

    from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    n = 0
    skipped: list[tuple[int, int]] = []
    end_reason = "end of file"
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    described: dict[int, dict[str, str]] = {}
    schema_by_name: dict[str, int] = {}
    with open(broken, "rb") as fin, open(out, "wb") as fout:
        size = os.fstat(fin.fileno()).st_size
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="oasis/recover")

        def channel_for(cid: int) -> int | None:
            if cid in channel_map:
                return channel_map[cid]
            desc = described.get(cid)
            if desc is None:
                return None
            name = desc.get("schema", "")
            if name not in schema_by_name:
                try:
                    schema_by_name[name] = w.register_schema(name, "ros2msg", msgs.msgdef(name).encode())
                except Exception:
                    schema_by_name[name] = 0
            channel_map[cid] = w.register_channel(desc.get("topic", f"/unknown_{cid}"), "cdr", schema_by_name[name])
            return channel_map[cid]

        buf: Any = mmap.mmap(fin.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        try:
            pos = len(_MAGIC) if buf[: len(_MAGIC)] == _MAGIC else 0
            done = False
            while pos < size and not done:
                parsed = _parse_record(buf, pos, strict=False)
                if parsed is None:
                    nxt = _resync(buf, pos + 1)
                    if nxt is None:
                        end_reason = f"torn or corrupt record at byte {pos} with nothing valid after it"
                        break
                    skipped.append((pos, nxt))
                    pos = nxt
                    continue
                records, pos = parsed
                for rec in records:
                    if isinstance(rec, Schema):
                        schema_map[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                        schema_by_name.setdefault(rec.name, schema_map[rec.id])
                    elif isinstance(rec, Channel):
                        if rec.id not in channel_map:
                            channel_map[rec.id] = w.register_channel(
                                rec.topic, rec.message_encoding, schema_map.get(rec.schema_id, 0), dict(rec.metadata)
                            )
                    elif isinstance(rec, Message):
                        ch = channel_for(rec.channel_id)
                        if ch is not None:
                            w.add_message(ch, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                            n += 1
                    elif isinstance(rec, Metadata):
                        if rec.name.startswith(CHANNEL_METADATA) and rec.name[len(CHANNEL_METADATA) :].isdigit():
                            described[int(rec.name[len(CHANNEL_METADATA) :])] = dict(rec.metadata)
                        w.add_metadata(rec.name, dict(rec.metadata))
                    elif isinstance(rec, Attachment):
                        w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                    elif isinstance(rec, (DataEnd, Footer)):
                        done = True  # the summary after it is rebuilt by the writer
        finally:
            if isinstance(buf, mmap.mmap):
                buf.close()
        w.finish()
    parts = [end_reason if not skipped or end_reason != "end of file" else "end of file"]
    if skipped:
        lost = sum(b - a for a, b in skipped)
        parts.append(
            f"skipped {len(skipped)} damaged region(s), {lost} bytes: "
            + ", ".join(f"{a}-{b}" for a, b in skipped[:5])
            + (" ..." if len(skipped) > 5 else "")
        )
    return n, "; ".join(parts)


def is_complete(path: str | Path) -> bool:
    """Whether ``path`` ends in a valid MCAP footer and summary (a finished recording)."""
    try:
        RecordingReader(path).close()
    except RecordingIncomplete:
        return False
    return True


def iter_payloads(path: str | Path) -> Iterator[tuple[str, bytes]]:
    """(stream, payload) in file order; for tests and tools."""
    with RecordingReader(path) as r:
        for m in r.messages():
            yield m.stream, m.payload

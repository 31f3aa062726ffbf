"""MCAP recordings of bus streams, readable by Foxglove and ROS 2 tooling.

Each stream is an MCAP channel whose topic is ``/<stream name>`` (``/sonar/ping``), message
encoding ``cdr`` and schema encoding ``ros2msg`` with the full ROS 2 definition, exactly as
rosbag2's MCAP storage writes them. Payload bytes are the bus payloads, unchanged: a
record -> replay round trip is bit-identical. ``log_time`` is the header stamp of the
message (the measurement time on the run clock) unless the caller gives another time.

Metadata records: ``oasis`` with the vehicle id and the OASIS version, and whatever else the
writer adds (a simulator writes its scenario and ground truth there). Every channel is also
described by a ``oasis.channel.<id>`` metadata record (topic, schema name), written outside the
chunks: MCAP puts Channel records inside the chunk of their first message, so without it a torn
first chunk would orphan every later message of its channels (drivers/record/recorder.recover).

Durability: :meth:`RecordingWriter.flush` with ``fsync`` closes the open chunk and fsyncs, so
a power cut loses only what came after the last such call (the recorder does it every
``[record] fsync_interval_s``).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from onboard import __version__
from onboard.bus import types as msgs
from onboard.bus.ros2 import offered_qos_profiles_yaml, stream_qos
from onboard.bus.streams import STREAMS, Stream

PROFILE = "ros2"
CHANNEL_METADATA = "oasis.channel."  # + channel id: {"topic", "schema"}


class RecordingIncomplete(ValueError):
    """The file has no summary/footer (the recorder was killed or lost power)."""


def topic_of(stream_name: str) -> str:
    return "/" + stream_name


def stream_of_topic(topic: str) -> str:
    return topic[1:] if topic.startswith("/") else topic


def _registry_entry(stream_name: str) -> Stream:
    if stream_name in STREAMS:
        return STREAMS[stream_name]
    for s in STREAMS.values():
        if s.matches(stream_name):
            return s
    raise KeyError(f"{stream_name!r} is not a registered stream")


class RecordingWriter:
    """Writes bus messages (typed or raw CDR) to an MCAP file."""

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        vehicle: str = "bluerov2",
        metadata: dict[str, str] | None = None,
        compression: str = "zstd",
        chunk_size: int = 1024 * 1024,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._writer = Writer(self._file, compression=comp, chunk_size=chunk_size)
        self._writer.start(profile=PROFILE, library=f"oasis/{__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self.count = 0
        self.bytes = 0
        self._writer.add_metadata("oasis", {"vehicle": vehicle, "version": __version__})
        for name, data in (metadata or {}).items():
            self.add_metadata(name, {"value": data} if isinstance(data, str) else data)
        self._closed = False

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    def add_attachment(
        self, name: str, data: bytes, media_type: str = "application/octet-stream", log_time_ns: int = 0
    ) -> None:
        self._writer.add_attachment(
            create_time=log_time_ns, log_time=log_time_ns, name=name, media_type=media_type, data=data
        )

    def _channel(self, stream_name: str) -> int:
        ch = self._channels.get(stream_name)
        if ch is not None:
            return ch
        msgtype = _registry_entry(stream_name).msgtype
        sid = self._schemas.get(msgtype)
        if sid is None:
            sid = self._writer.register_schema(name=msgtype, encoding="ros2msg", data=msgs.msgdef(msgtype).encode())
            self._schemas[msgtype] = sid
        # the ros2 profile's required channel metadata: what `ros2 bag play` offers (the map latched)
        qos = {"offered_qos_profiles": offered_qos_profiles_yaml(stream_qos(stream_name))}
        ch = self._writer.register_channel(
            topic=topic_of(stream_name), message_encoding="cdr", schema_id=sid, metadata=qos
        )
        self._channels[stream_name] = ch
        self._writer.add_metadata(f"{CHANNEL_METADATA}{ch}", {"topic": topic_of(stream_name), "schema": msgtype})
        return ch

    def write(self, stream_name: str, msg: Any, log_time_ns: int | None = None) -> None:
        """Write a typed message; log time defaults to its header stamp."""
        spec = _registry_entry(stream_name)
        if getattr(msg, "__msgtype__", None) != spec.msgtype:
            raise TypeError(f"{stream_name} carries {spec.msgtype}, got {getattr(msg, '__msgtype__', type(msg))}")
        t = log_time_ns if log_time_ns is not None else msgs.stamp_ns(msg) if hasattr(msg, "header") else 0
        self.write_raw(stream_name, msgs.encode(msg, spec.msgtype), t)

    def write_raw(self, stream_name: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write a CDR payload as it travelled on the bus."""
        ch = self._channel(stream_name)
        seq = self._seq.get(stream_name, 0) + 1
        self._seq[stream_name] = seq
        self._writer.add_message(
            channel_id=ch,
            log_time=int(log_time_ns),
            data=bytes(payload),
            publish_time=int(publish_time_ns if publish_time_ns is not None else log_time_ns),
            sequence=seq,
        )
        self.count += 1
        self.bytes += len(payload)

    def flush(self, fsync: bool = False) -> None:
        """Close the open chunk and push everything to the OS: a crash of the process after this
        loses nothing written so far (the file then lacks only its summary; ``oasis record
        --recover`` rebuilds it). With ``fsync`` also to the disk, so a power cut does not either."""
        if not self._closed:
            self._writer.flush()
            if fsync:
                os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())  # the footer too: a finished file survives a power cut
            self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class RecordedMessage:
    stream: str  # concrete stream name, e.g. "health/mapper"
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    payload: bytes

    def decode(self) -> Any:
        return msgs.decode(self.payload, self.msgtype)


class RecordingReader:
    """Reads an OASIS (or any ROS 2 CDR) MCAP recording in log-time order."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._file = open(self.path, "rb")
        self._reader = make_reader(self._file)
        try:
            self._reader.get_summary()
        except Exception as exc:  # mcap raises several types for a missing or torn footer/summary
            self._file.close()
            raise RecordingIncomplete(
                f"{self.path} has no valid summary/footer ({exc.__class__.__name__}: {exc}): the recorder was "
                f"killed or lost power. Recover it with: oasis record {self.path.with_suffix('.recovered.mcap')} "
                f"--recover {self.path}"
            ) from None

    def metadata(self) -> dict[str, dict[str, str]]:
        return {
            m.name: dict(m.metadata) for m in self._reader.iter_metadata() if not m.name.startswith(CHANNEL_METADATA)
        }

    def attachments(self) -> dict[str, bytes]:
        return {a.name: bytes(a.data) for a in self._reader.iter_attachments()}

    def streams(self) -> dict[str, tuple[str, int]]:
        """{stream name: (message type, message count)} from the summary."""
        summary = self._reader.get_summary()
        out: dict[str, tuple[str, int]] = {}
        if summary is None:
            return out
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            out[stream_of_topic(ch.topic)] = (schema.name if schema else "", counts.get(cid, 0))
        return out

    def time_range_ns(self) -> tuple[int, int]:
        summary = self._reader.get_summary()
        if summary is None or summary.statistics is None:
            return (0, 0)
        return (summary.statistics.message_start_time, summary.statistics.message_end_time)

    def messages(
        self, streams: list[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RecordedMessage]:
        """Messages in log-time order, from ``start_ns`` (inclusive) to ``end_ns`` (exclusive)."""
        topics = [topic_of(s) for s in streams] if streams else None
        for schema, channel, message in self._reader.iter_messages(
            topics=topics, starting_at=start_ns, ending_before=end_ns, log_time_order=True
        ):
            yield RecordedMessage(
                stream_of_topic(channel.topic),
                schema.name if schema else "",
                message.log_time,
                message.publish_time,
                bytes(message.data),
            )

    def decoded(
        self, streams: list[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[str, int, Any]]:
        """``(stream, log_time_ns, typed message)`` in order: what LockstepPipeline.run takes."""
        for m in self.messages(streams, start_ns, end_ns):
            yield m.stream, m.log_time_ns, m.decode()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

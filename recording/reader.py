"""Read proprio recordings back with the ``mcap`` library, complete or cut short.

:class:`RecordingFile` streams a file record by record (mcap's ``StreamReader``),
so it reads a finalized file and one whose writer was killed alike: everything up
to the last complete chunk is returned and ``truncated`` tells that the tail
(summary, index, maybe a partial chunk) is missing.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from proprio.recording.session import METADATA_NAME

try:  # the compressors mcap uses; their errors mean a damaged chunk
    from zstandard import ZstdError
except ImportError:  # pragma: no cover
    ZstdError = ValueError  # type: ignore[misc, assignment]

_DAMAGE = (McapError, struct.error, EOFError, ValueError, ZstdError, RuntimeError)


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: dict[str, Any]


@dataclass
class RecordingFile:
    """One MCAP file.  ``metadata`` and ``attachments`` fill in as records are read
    (the recorder writes them first, so they are known after the first message)."""

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    truncated: bool = False
    damage: str | None = None
    complete: bool = False

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Messages in file order (the recorder writes them in cycle order), decoded from JSON."""
        wanted = set(topics) if topics is not None else None
        with open(self.path, "rb") as f:
            reader = StreamReader(f, record_size_limit=1 << 30)
            it = reader.records
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    break
                except _DAMAGE as e:  # a file cut short: keep what was read
                    self.truncated = True
                    self.damage = f"{type(e).__name__}: {e}"
                    break
                if isinstance(rec, Message):
                    ch = self.channels.get(rec.channel_id)
                    if ch is None or (wanted is not None and ch.topic not in wanted):
                        continue
                    if ch.message_encoding != "json":
                        continue
                    yield RecordedMessage(ch.topic, rec.log_time, rec.publish_time, rec.sequence, json.loads(rec.data))
                elif isinstance(rec, Channel):
                    self.channels[rec.id] = rec
                elif isinstance(rec, Schema):
                    self.schemas[rec.id] = rec
                elif isinstance(rec, Metadata):
                    self.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    self.attachments[rec.name] = bytes(rec.data)
                elif isinstance(rec, Footer):
                    self.complete = True

    def scan(self) -> RecordingFile:
        """Read the whole file once (fills metadata, channels, truncated) and return self."""
        for _ in self.messages(topics=()):
            pass
        return self

    @property
    def session(self) -> dict[str, str]:
        return self.metadata.get(METADATA_NAME, {})


def recording_files(paths: Iterable[str | Path]) -> list[Path]:
    """The MCAP files named, with directories expanded to their ``*.mcap`` in name order
    (rotated files of one session sort in recording order)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out.extend(sorted(p.glob("*.mcap")))
        else:
            out.append(p)
    return out


def read_topic(path: str | Path, topic: str) -> list[RecordedMessage]:
    """Every message of one topic, across the rotated files of a directory or one file."""
    msgs: list[RecordedMessage] = []
    for f in recording_files([path]):
        msgs.extend(RecordingFile(f).messages([topic]))
    return msgs

"""Start-up recovery: every `.part` a crash left behind becomes a readable, indexed `.mcap`.

A `.part` holds a valid MCAP prefix: the header, then whole chunks, each written at a flush,
and top-level metadata and attachment records; a crash can only cut the last record short. The
stream reader walks it record by record (checking chunk CRCs) and every complete record is
copied into a new file until the first broken one. The copy gets a `labd.recovery` metadata
record saying what was salvaged and why it stopped, and is named `….recovered.mcap`. It is
written beside the `.part` as `….recovering`, fsynced and renamed, and only then is the `.part`
deleted, so a crash during recovery just means recovering again.
"""

from __future__ import annotations

import contextlib
import os
from collections import Counter
from collections.abc import Collection
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Final

import structlog
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from labd.durability import fsync_directory
from labd.recorder import metadata
from labd.recorder.mcap_file import CHUNK_SIZE_BYTES, LIBRARY, PROFILE
from labd.recorder.naming import PART_SUFFIX, recovered_path, recovering_path

log = structlog.get_logger("labd.recovery")

# No record labd writes comes near this; a corrupt length field must not make the reader try
# to allocate gigabytes.
_RECORD_SIZE_LIMIT: Final = 1024 * 1024 * 1024


@dataclass
class _Salvage:
    messages: Counter[str] = field(default_factory=Counter)
    bytes_recovered: int = 0
    complete: bool = False
    stopped_by: str = "end of data"


def recover(data_dir: Path, *, skip: Collection[Path] = ()) -> list[Path]:
    """Recover every `*.mcap.part` under `data_dir` (any depth) except those in `skip` (files
    still being written); returns the recovered files' paths. A part that cannot be copied (a
    full disk) is kept and logged, not raised. Run it at start-up, before any trial opens; it
    reads and rewrites whole files, so call it off the event loop."""
    skipped = {Path(p).resolve() for p in skip}
    parts = sorted(p for p in Path(data_dir).rglob("*" + PART_SUFFIX)
                   if p.is_file() and p.resolve() not in skipped)
    recovered = []
    for part in parts:
        try:
            recovered.append(recover_part(part))
        except OSError as exc:
            # A full disk has no room for the copy: keep the .part (nothing is lost) and start
            # anyway; the next start-up tries again.
            with contextlib.suppress(OSError):
                recovering_path(part).unlink(missing_ok=True)
            log.warning("recording.recovery_failed", part=str(part), error=str(exc))
    return recovered


def recover_part(part: Path) -> Path:
    """Rewrite one `.part` as `….recovered.mcap` (see the module docstring); returns its path."""
    scratch, target = recovering_path(part), recovered_path(part)
    with open(part, "rb") as source, open(scratch, "wb") as out:
        writer = Writer(out, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.LZ4)
        writer.start(profile=PROFILE, library=f"{LIBRARY} (recovered)")
        salvage = _copy_complete_records(source, writer)
        writer.add_metadata(metadata.RECOVERY, metadata.encode({
            "source": part.name,
            "recovered_at_utc": datetime.now(UTC).isoformat(),
            "bytes_in_part": part.stat().st_size,
            "bytes_recovered": salvage.bytes_recovered,
            "messages": dict(salvage.messages),
            "file_was_complete": salvage.complete,
            "stopped_by": salvage.stopped_by,
        }, "recovery"))
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(scratch, target)
    fsync_directory(target.parent)
    part.unlink()
    fsync_directory(part.parent)
    return target


def _copy_complete_records(source: IO[bytes], writer: Writer) -> _Salvage:
    """Copy schemas, channels, messages, metadata and attachments until the first broken
    record; ids are renumbered by the new writer, and summary repeats are skipped."""
    salvage = _Salvage()
    schema_ids: dict[int, int] = {0: 0}
    channels: dict[int, tuple[int, str]] = {}
    reader = StreamReader(source, validate_crcs=True, record_size_limit=_RECORD_SIZE_LIMIT)
    try:
        for record in reader.records:
            if isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding,
                                                               record.data)
            elif isinstance(record, Channel) and record.id not in channels:
                channel_id = writer.register_channel(record.topic, record.message_encoding,
                                                     schema_ids[record.schema_id], record.metadata)
                channels[record.id] = (channel_id, record.topic)
            elif isinstance(record, Message):
                channel_id, topic = channels[record.channel_id]
                writer.add_message(channel_id, log_time=record.log_time, data=record.data,
                                   publish_time=record.publish_time, sequence=record.sequence)
                salvage.messages[topic] += 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, record.metadata)
            elif isinstance(record, Attachment):
                writer.add_attachment(create_time=record.create_time, log_time=record.log_time,
                                      name=record.name, media_type=record.media_type,
                                      data=record.data)
            elif isinstance(record, Footer):
                salvage.complete = True
            salvage.bytes_recovered = source.tell()
    except Exception as exc:  # whatever broke, everything before it is whole and kept
        salvage.stopped_by = f"{type(exc).__name__}: {exc}".rstrip(": ")
    return salvage

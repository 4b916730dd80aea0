"""One trial's MCAP file, written synchronously: the writer thread is its only user.

The file is created as `….mcap.part` (exclusively: an existing file is never overwritten), gets
the schemas, channels, opening metadata and the recipe attachment, then messages; `flush()`
closes the current chunk and hands it to the OS, so a crash loses at most the chunk being built.
`finish()` adds the trial row, writes the summary and index, fsyncs, and renames to `….mcap`.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from io import BufferedWriter
from pathlib import Path
from typing import Final

import numpy as np
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema
from numpy.typing import NDArray
from pydantic import BaseModel

from labd.durability import fsync_directory
from labd.recorder import metadata, topics
from labd.recorder.naming import FINAL_SUFFIX, part_path

# Small chunks: each 768 kB ROI frame closes the chunk it lands in, so every copy, the CRC and
# the lz4 pass run on data that is still in the CPU cache. Measured on the lab-class 2-core VM
# (benchmarks/bench_recorder.py): 256 KiB chunks write ~2.6× faster than 32 MiB ones, at the
# same ratio (lz4's window is 64 KiB). When only small JSON messages flow, the flush cadence
# closes the chunk instead.
CHUNK_SIZE_BYTES: Final = 256 * 1024
PROFILE: Final = ""  # no ROS profile: protobuf and JSON channels
LIBRARY: Final = "labd.recorder"


@dataclass(frozen=True)
class OpeningRecords:
    """Everything written when the file opens. Metadata maps are already JSON-encoded."""

    recipe_json: str
    recipe: dict[str, str]
    config: dict[str, str]
    calibration: dict[str, str]
    versions: dict[str, str]
    clock: dict[str, str]
    attachment_time_ns: int
    models: dict[str, str] | None = None  # learned models' cards; None: analytic only


def encode_image(log_time: int, image: NDArray[np.uint8], frame: str) -> bytes:
    """A Mono8 image as a serialised foxglove.RawImage stamped with its log time."""
    height, width = image.shape
    message = RawImage(width=width, height=height, encoding="mono8", step=width,
                       data=image.tobytes(), frame_id=frame)
    message.timestamp.FromNanoseconds(log_time)
    return message.SerializeToString()


class TrialFile:
    """The MCAP writer of one trial. Not thread-safe: one thread opens, writes and finishes."""

    def __init__(self, final_path: Path, opening: OpeningRecords, *,
                 compression: CompressionType = CompressionType.LZ4) -> None:
        self.final_path = final_path
        self.part_path = part_path(final_path)
        self._opening = opening
        self._compression = compression
        self._stream: BufferedWriter | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}

    def open(self) -> None:
        """Create the `.part` (choosing a free name if the planned one is taken) and write the
        file's opening: header, schemas, channels, metadata, the recipe attachment."""
        self.final_path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = self._create_exclusive()
        writer = Writer(self._stream, chunk_size=CHUNK_SIZE_BYTES, compression=self._compression)
        writer.start(profile=PROFILE, library=LIBRARY)
        image_schema = register_schema(writer, RawImage)
        for topic in topics.IMAGE_TOPICS:
            self._channels[topic] = writer.register_channel(topic, "protobuf", image_schema)
        for spec in topics.JSON_TOPICS:
            schema_id = writer.register_schema(spec.schema_name, "jsonschema", spec.schema_json())
            self._channels[spec.topic] = writer.register_channel(spec.topic, "json", schema_id)
        opening = self._opening
        writer.add_metadata(metadata.RECIPE, opening.recipe)
        writer.add_metadata(metadata.CONFIG, opening.config)
        writer.add_metadata(metadata.CALIBRATION, opening.calibration)
        writer.add_metadata(metadata.VERSIONS, opening.versions)
        writer.add_metadata(metadata.CLOCK, opening.clock)
        if opening.models:
            writer.add_metadata(metadata.MODELS, opening.models)
        writer.add_attachment(create_time=opening.attachment_time_ns,
                              log_time=opening.attachment_time_ns, name="recipe.json",
                              media_type="application/json", data=opening.recipe_json.encode())
        writer.flush()
        self._writer = writer

    def _create_exclusive(self) -> BufferedWriter:
        stem = self.final_path.name.removesuffix(FINAL_SUFFIX)
        for attempt in range(1, 1000):
            name = stem if attempt == 1 else f"{stem}-{attempt}"
            final = self.final_path.with_name(name + FINAL_SUFFIX)
            if final.exists():
                continue
            try:
                stream = open(part_path(final), "xb")  # noqa: SIM115 (owned until finish)
            except FileExistsError:
                continue
            self.final_path, self.part_path = final, part_path(final)
            return stream
        raise FileExistsError(f"no free file name for {self.final_path}")

    def write_image(self, log_time: int, sequence: int, image: NDArray[np.uint8],
                    frame: str, topic: str = topics.CAMERA_IMAGE) -> int:
        """Add one frame (or band, on `/camera/band`); returns the serialised message size
        (bytes)."""
        data = encode_image(log_time, image, frame)
        self._require_writer().add_message(self._channels[topic], log_time=log_time,
                                           data=data, publish_time=log_time, sequence=sequence)
        return len(data)

    def write_json(self, topic: str, log_time: int, sequence: int, message: BaseModel) -> int:
        """Add one JSON message (fields left unset are omitted); returns its size (bytes)."""
        data = message.__pydantic_serializer__.to_json(message, exclude_none=True)
        self._require_writer().add_message(self._channels[topic], log_time=log_time, data=data,
                                           publish_time=log_time, sequence=sequence)
        return len(data)

    def flush(self) -> int:
        """Close the chunk in progress and hand it to the OS; returns the file size (bytes)."""
        writer = self._require_writer()
        writer.flush()
        return self.size()

    def size(self) -> int:
        return 0 if self._stream is None else self._stream.tell()

    def finish(self, trial_row: dict[str, str]) -> Path:
        """Add the trial row, write summary and indexes, fsync, rename to `.mcap`; the path."""
        writer = self._require_writer()
        writer.add_metadata(metadata.TRIAL, trial_row)
        writer.finish()
        stream = self._require_stream()
        stream.flush()
        os.fsync(stream.fileno())
        stream.close()
        self._writer = None
        if self.final_path.exists():  # never clobber: the .part stays for recovery
            raise FileExistsError(f"{self.final_path} appeared while the trial was written")
        os.rename(self.part_path, self.final_path)
        fsync_directory(self.final_path.parent)
        return self.final_path

    def abandon(self) -> None:
        """Close the file after a failure, leaving the `.part` for start-up recovery."""
        self._writer = None
        if self._stream is not None and not self._stream.closed:
            # The disk already failed us; recovery works from whatever reached it.
            with contextlib.suppress(OSError):
                self._stream.close()

    def _require_writer(self) -> Writer:
        if self._writer is None:
            raise RuntimeError(f"{self.part_path.name} is not open for writing")
        return self._writer

    def _require_stream(self) -> BufferedWriter:
        if self._stream is None:
            raise RuntimeError(f"{self.part_path.name} was never opened")
        return self._stream

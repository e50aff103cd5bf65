"""``handover record FILE.mcap``: every message on ``<root>/**`` into an MCAP file that
Foxglove opens, and :func:`read_recording`, which decodes such a file back to the messages.

One subscriber on the root; its callback only stamps the sample with the wall time of receipt
and queues it (no Zenoh calls there); the main thread validates each sample against the
catalogue (:mod:`protocol.catalog`) and writes it with :class:`mcap.writer.Writer` (zstd
chunks). One MCAP channel per key, its topic the key; every channel's metadata holds the
Zenoh ``key`` and ``zenoh_encoding`` it came with:

- **JSON messages** (every catalogued key but the cameras): the payload as received,
  ``message_encoding`` ``"json"``, under a schema named ``handover.<Model>`` with encoding
  ``"jsonschema"`` holding the pydantic model's JSON Schema, so Foxglove decodes them.
- **Images** (``camera/rgb``, ``camera/depth``): a ``foxglove.RawImage`` in JSON (Foxglove's
  Image panel shows it): ``timestamp`` {sec, nsec} (the header's sim stamp), ``frame_id``,
  ``width``, ``height``, ``encoding`` (``rgb8``, or ``16UC1`` for the ``mono16`` depth in mm,
  little endian), ``step`` (bytes per row) and ``data`` (the pixels, base64), plus ``header``,
  the sample's :class:`~protocol.messages.ImageHeader` attachment, so nothing is lost.
- **Anything else** (a key with no catalogue entry, or a catalogued key whose sample fails
  validation; the latter on the topic ``"<key> (invalid)"``, counted and logged): the raw
  payload, with ``message_encoding`` ``"json"`` when it parses as a JSON object and ``""``
  otherwise, and no schema.

Times: ``log_time`` is the wall time of receipt (ns since the Unix epoch); ``publish_time`` the
message's sim ``stamp`` (ns; it restarts at every episode reset), or the log time for a
message without one. Liveliness tokens are not samples and never reach the subscriber; DELETE
samples carry no message and are counted, not written.

The metadata record ``handover.recording`` (before the first message) holds the key ``root``,
the endpoints and the wall start time; ``handover.recording.end`` the counts and what stopped
it. The file is finished (summary and index written, session closed) on SIGINT, SIGTERM or
after ``--duration S`` of wall time since the subscriber was declared. The Zenoh flags are the
common ones (:func:`protocol.session.add_zenoh_args`), so ``HANDOVER_ZENOH_*`` configure it as
a child of ``handover up``.
"""

from __future__ import annotations

import argparse
import base64
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NamedTuple, NoReturn

import zenoh
from mcap.exceptions import InvalidMagic
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Message as McapMessage
from mcap.records import Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from protocol import codec
from protocol import messages as m
from protocol.catalog import Entry, model_for_key
from protocol.keys import DEFAULT_ROOT, Keys
from protocol.session import (
    ZenohSettings,
    add_zenoh_args,
    declare_alive,
    open_session,
    settings_from_args,
)

log = logging.getLogger("record")

RAW_IMAGE_SCHEMA_NAME = "foxglove.RawImage"
SCHEMA_PREFIX = "handover."
"""Schema names of JSON messages: ``handover.<Model>``, the model's class name."""
FOXGLOVE_IMAGE_ENCODING = {"rgb8": "rgb8", "mono16": "16UC1"}
"""Our image encodings by Foxglove's names (``16UC1``: one little-endian uint16, mm)."""
BYTES_PER_PIXEL = {"rgb8": 3, "mono16": 2}
INVALID_SUFFIX = " (invalid)"
"""Topic suffix of the channel that keeps the samples of a catalogued key that failed
validation."""
LIVELINESS_ROLE = "observer"
"""The recorder's liveliness key is ``<root>/alive/observer/record``."""
PROGRESS_PERIOD_S = 5.0
CHUNK_SIZE_BYTES = 4 * 1024 * 1024
"""MCAP chunk size before compression: about a dozen base64 camera frames of 320 x 240."""
METADATA_NAME = "handover.recording"
DRAIN_BUDGET_S = 0.25
"""Most wall time the loop writes before it looks at the clock and the stop flag again."""

RAW_IMAGE_SCHEMA: dict[str, Any] = {
    "title": RAW_IMAGE_SCHEMA_NAME,
    "description": "A raw image (Foxglove's RawImage), with the handover ImageHeader it came with",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object", "title": "time", "description": "sim time of the image",
            "properties": {"sec": {"type": "integer", "minimum": 0},
                           "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
        },
        "frame_id": {"type": "string",
                     "description": "camera optical frame: +x right, +y down, +z forward"},
        "width": {"type": "integer", "minimum": 0, "description": "image width, px"},
        "height": {"type": "integer", "minimum": 0, "description": "image height, px"},
        "encoding": {"type": "string", "description": "rgb8, or 16UC1 for depth in mm"},
        "step": {"type": "integer", "minimum": 0, "description": "bytes per row"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "the pixels"},
        "header": {**m.ImageHeader.model_json_schema(),
                   "description": "the sample's ImageHeader attachment, as the sim sent it"},
    },
}


class RecordingError(ValueError):
    """A recording that cannot be read: missing, not MCAP, damaged, or a message that does not
    decode to its schema."""


class TruncatedRecording(RecordingError):
    """The file ends before its writer finished it; ``messages`` whole ones came before."""

    def __init__(self, reason: str, messages: int) -> None:
        super().__init__(reason)
        self.messages = messages


def check_path(path: Path, *, overwrite: bool = False) -> None:
    """Raise ``ValueError`` unless a recording can be written at ``path``: a name ending in
    ``.mcap``, not a directory, not an existing file (unless ``overwrite``), in a writable
    directory. ``handover up --record`` checks it too, before it starts anything."""
    if path.suffix != ".mcap":
        raise ValueError(f"{path}: the file name must end in .mcap")
    if path.is_dir():
        raise ValueError(f"{path} is a directory")
    if path.exists() and not overwrite:
        raise ValueError(f"{path}: the file exists (--overwrite replaces it)")
    parent = path.parent
    if not parent.is_dir():
        raise ValueError(f"no directory {parent} to write {path.name} in")
    if not os.access(parent, os.W_OK):
        raise ValueError(f"cannot write in {parent}")


@dataclass(frozen=True)
class RecordConfig:
    """What ``handover record`` does, built once from the command line."""

    path: Path
    """The MCAP file to write."""
    zenoh: ZenohSettings
    duration_s: float | None = None
    """Stop after this many wall seconds of recording; None: until SIGINT/SIGTERM."""
    overwrite: bool = False
    """Replace an existing file at ``path`` (else refuse)."""
    progress_period_s: float = PROGRESS_PERIOD_S
    """Wall seconds between progress lines on stderr."""

    def __post_init__(self) -> None:
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"--duration must be > 0 s, got {self.duration_s:g}")
        check_path(self.path, overwrite=self.overwrite)
        if self.progress_period_s <= 0:
            raise ValueError("the progress period must be > 0 s")


@dataclass(frozen=True)
class Received:
    """One sample as the subscriber's callback queued it."""

    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None
    log_time_ns: int
    """Wall time of receipt, ns since the Unix epoch."""


def _stamp_ns(stamp_s: float) -> int:
    return max(0, round(stamp_s * 1e9))


def _raw_image_json(image: codec.Image, payload: bytes) -> bytes:
    h = image.header
    ns = _stamp_ns(h.stamp)
    head = {
        "timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000},
        "frame_id": h.frame, "width": h.width, "height": h.height,
        "encoding": FOXGLOVE_IMAGE_ENCODING[h.encoding],
        "step": h.width * BYTES_PER_PIXEL[h.encoding],
    }
    # The pixels dominate: splice their base64 in rather than building a str of them.
    return (json.dumps(head)[:-1].encode() + b', "data": "' + base64.b64encode(payload)
            + b'", "header": ' + codec.encode(h) + b"}")


class McapRecorder:
    """Writes received samples into an MCAP stream (no Zenoh: the recording loop feeds it, and
    so can a test). Call :meth:`finish` once at the end."""

    def __init__(self, stream: IO[bytes], keys: Keys, *,
                 metadata: dict[str, str] | None = None,
                 chunk_size_bytes: int = CHUNK_SIZE_BYTES) -> None:
        self._stream = stream
        self._keys = keys
        self._writer = Writer(stream, chunk_size=chunk_size_bytes,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="handover record")
        self._writer.add_metadata(METADATA_NAME, {"root": keys.root, **(metadata or {})})
        self._entries: dict[str, Entry | None] = {}
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str, str, str], int] = {}
        self.messages = 0
        """Messages written."""
        self.deletes = 0
        """DELETE samples seen (not written)."""
        self.invalid: dict[str, int] = {}
        """Samples per catalogued key that failed validation (written raw)."""
        self._finished = False

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (the open chunk is not yet in it)."""
        return self._stream.tell()

    @property
    def channels(self) -> int:
        return len(self._channels)

    def _entry(self, key: str) -> Entry | None:
        if key not in self._entries:
            self._entries[key] = model_for_key(key, self._keys)
        return self._entries[key]

    def _schema(self, name: str, schema: dict[str, Any]) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode())
        return self._schemas[name]

    def _channel(self, topic: str, key: str, message_encoding: str, schema_name: str,
                 zenoh_encoding: str, extra: dict[str, str] | None = None) -> int:
        ident = (topic, message_encoding, schema_name, zenoh_encoding)
        if ident not in self._channels:
            schema_id = self._schemas.get(schema_name, 0)
            self._channels[ident] = self._writer.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=schema_id,
                metadata={"key": key, "zenoh_encoding": zenoh_encoding, **(extra or {})})
        return self._channels[ident]

    def _count_invalid(self, key: str, reason: str) -> None:
        n = self.invalid.get(key, 0) + 1
        self.invalid[key] = n
        if n <= 5 or n % 100 == 0:
            log.warning("invalid message #%d on %s (recorded raw): %s", n, key, reason)

    def write(self, s: Received) -> None:
        """Validate one sample against the catalogue and write it on its key's channel."""
        entry = self._entry(s.key)
        if entry is not None:
            try:
                if entry.model is m.ImageHeader:
                    image = codec.decode_image(s.payload, s.attachment)
                    self._schema(RAW_IMAGE_SCHEMA_NAME, RAW_IMAGE_SCHEMA)
                    ch = self._channel(s.key, s.key, "json", RAW_IMAGE_SCHEMA_NAME, s.encoding,
                                       {"image_encoding": image.header.encoding})
                    self._put(ch, s.log_time_ns, _stamp_ns(image.header.stamp),
                              _raw_image_json(image, s.payload))
                    return
                msg = codec.decode_json(entry.model, s.payload, s.encoding)
            except codec.DecodeError as exc:
                self._count_invalid(s.key, exc.reason)
                self._write_raw(s, s.key + INVALID_SUFFIX,
                                {"invalid_for": entry.model.__name__})
                return
            name = SCHEMA_PREFIX + entry.model.__name__
            self._schema(name, entry.model.model_json_schema())
            ch = self._channel(s.key, s.key, "json", name, s.encoding)
            stamp = getattr(msg, "stamp", None)
            self._put(ch, s.log_time_ns, s.log_time_ns if stamp is None else _stamp_ns(stamp),
                      s.payload)
            return
        self._write_raw(s, s.key)

    def _write_raw(self, s: Received, topic: str, extra: dict[str, str] | None = None) -> None:
        try:
            is_json = isinstance(json.loads(s.payload), dict)
        except ValueError:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
            is_json = False
        ch = self._channel(topic, s.key, "json" if is_json else "", "", s.encoding, extra)
        self._put(ch, s.log_time_ns, s.log_time_ns, s.payload)

    def delete(self) -> None:
        """Count a DELETE sample (it carries no message)."""
        self.deletes += 1

    def _put(self, channel_id: int, log_time_ns: int, publish_time_ns: int, data: bytes) -> None:
        self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=data,
                                 publish_time=publish_time_ns, sequence=self.messages)
        self.messages += 1

    def finish(self, metadata: dict[str, str] | None = None) -> None:
        """Write the closing metadata, summary and index (once)."""
        if self._finished:
            return
        self._finished = True
        self._writer.add_metadata(METADATA_NAME + ".end", {
            "messages": str(self.messages), "deletes": str(self.deletes),
            "invalid": json.dumps(self.invalid), **(metadata or {})})
        self._writer.finish()


# -- the command ------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="the MCAP file to write")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop S seconds of wall time after recording began (default: until "
                        "Ctrl-C or SIGTERM)")
    p.add_argument("--overwrite", action="store_true", help="replace FILE if it exists")
    add_zenoh_args(p)


def _refuse(msg: str) -> NoReturn:
    print(f"handover record: {msg}", file=sys.stderr)
    raise SystemExit(2)


def config_from_args(args: argparse.Namespace) -> RecordConfig:
    """The :class:`RecordConfig` the command line describes; exit 2 with the reason if bad."""
    try:
        return RecordConfig(path=Path(args.file), zenoh=settings_from_args(args),
                            duration_s=args.duration, overwrite=args.overwrite)
    except ValueError as exc:
        _refuse(str(exc))


class _Inbox:
    """The samples between the subscriber's callback and the writing loop."""

    def __init__(self) -> None:
        self._q: queue.SimpleQueue[Received | None] = queue.SimpleQueue()

    def on_sample(self, sample: zenoh.Sample) -> None:
        """The subscriber's callback: no Zenoh calls here, only the bytes into the queue."""
        if sample.kind == zenoh.SampleKind.DELETE:
            self._q.put(None)
            return
        att = sample.attachment
        self._q.put(Received(str(sample.key_expr), sample.payload.to_bytes(),
                             str(sample.encoding), att.to_bytes() if att is not None else None,
                             time.time_ns()))

    def __len__(self) -> int:
        return self._q.qsize()

    def drain(self, rec: McapRecorder, timeout_s: float, budget_s: float | None) -> None:
        """Write what is queued, waiting up to ``timeout_s`` for the first sample; return
        after ``budget_s`` (the stream may never pause) so the loop sees stop and time."""
        until = None if budget_s is None else time.monotonic() + budget_s
        try:
            s = self._q.get(timeout=timeout_s) if timeout_s > 0 else self._q.get_nowait()
            while True:
                if s is None:
                    rec.delete()
                else:
                    rec.write(s)
                if until is not None and time.monotonic() >= until:
                    return
                s = self._q.get_nowait()
        except queue.Empty:
            pass


def record(config: RecordConfig, stop: threading.Event) -> McapRecorder | None:
    """Record until ``stop`` is set or ``config.duration_s`` has passed; return the finished
    recorder (its counters), or None if stopped while the session opened (no file then).
    Raises :class:`~protocol.session.RouterUnreachable`."""
    settings = config.zenoh
    inbox = _Inbox()
    with open_session(settings) as session:
        if stop.is_set():
            log.info("stopped before recording began: no file written")
            return None
        with config.path.open("wb") as stream:
            rec = McapRecorder(stream, settings.keys, metadata={
                "connect": ",".join(settings.connect), "started_wall_ns": str(time.time_ns())})
            sub = session.declare_subscriber(settings.keys.everything, inbox.on_sample)
            token = declare_alive(session, settings.keys, LIVELINESS_ROLE, "record")
            start = time.monotonic()
            end = None if config.duration_s is None else start + config.duration_s
            log.info("recording %s to %s", settings.keys.everything, config.path)
            next_progress = start + config.progress_period_s
            reason = "signal"
            try:
                while not stop.is_set():
                    now = time.monotonic()
                    if end is not None and now >= end:
                        reason = "duration"
                        break
                    inbox.drain(rec, 0.1, DRAIN_BUDGET_S)
                    if now >= next_progress:
                        next_progress = now + config.progress_period_s
                        log.info("%d messages, %.1f MB written, %d channels, %.0f s, %d queued",
                                 rec.messages, rec.bytes_written / 1e6, rec.channels,
                                 now - start, len(inbox))
            finally:
                sub.undeclare()
                token.undeclare()
                inbox.drain(rec, 0.0, None)
                rec.finish({"stopped_by": reason,
                            "duration_s": f"{time.monotonic() - start:.3f}"})
            log.info("done (%s): %d messages, %.1f MB, %d channels, %d invalid in %s", reason,
                     rec.messages, rec.bytes_written / 1e6, rec.channels,
                     sum(rec.invalid.values()), config.path)
    return rec


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set())
                for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        record(config, stop)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0


# -- reading ----------------------------------------------------------------------------------
class Recorded(NamedTuple):
    """One message of a recording, decoded."""

    key: str
    """The Zenoh key it came on."""
    log_time_ns: int
    """Wall time of receipt, ns since the Unix epoch."""
    message: BaseModel | codec.Image | bytes
    """The validated model, the image, or (a raw channel) the payload as received."""


_SKIP = object()


def _model_by_schema(name: str) -> type[BaseModel]:
    model = getattr(m, name.removeprefix(SCHEMA_PREFIX), None)
    if not (name.startswith(SCHEMA_PREFIX) and isinstance(model, type)
            and issubclass(model, BaseModel)):
        raise RecordingError(f"schema {name!r} names no message model")
    return model


def _decode_raw_image(data: bytes) -> codec.Image:
    obj = json.loads(data)
    header = m.ImageHeader.model_validate(obj["header"])
    return codec.decode_image(base64.b64decode(obj["data"], validate=True), codec.encode(header))


def recording_root(path: str | Path) -> str:
    """The key root a ``handover record`` file was made under (its ``handover.recording``
    metadata, written before the first message); the default root if it has none."""
    try:
        with Path(path).open("rb") as stream:
            for record in StreamReader(stream).records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    return record.metadata.get("root", DEFAULT_ROOT)
                if isinstance(record, McapMessage):
                    break
    except Exception:  # not MCAP, or cut off: read_recording says what is wrong with it
        pass
    return DEFAULT_ROOT


def read_recording(path: str | Path, *, include_raw: bool = True,
                   wanted: Callable[[str], bool] | None = None) -> Iterator[Recorded]:
    """Every message of a ``handover record`` file in the order it was received, decoded to
    its model (JSON channels), to a :class:`protocol.codec.Image` (``foxglove.RawImage``
    channels) or, with ``include_raw``, left as bytes (channels without a schema).
    ``wanted(key)`` False skips a key's messages undecoded.

    Raises :class:`RecordingError` for a missing, non-MCAP or damaged file, or a message
    that does not decode; :class:`TruncatedRecording` after the last whole message of a file
    whose writer never finished it (a recorder killed).
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    decoders: dict[int, Any] = {}
    with path.open("rb") as stream:
        try:
            summary = make_reader(stream).get_summary()
        except Exception:  # no footer and summary to trust: read it from the start
            summary = None
        stream.seek(0)
        reader = make_reader(stream) if summary is not None else NonSeekingReader(stream)
        n = 0
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                key = channel.metadata.get("key", channel.topic)
                if channel.id not in decoders:
                    if wanted is not None and not wanted(key):
                        decoders[channel.id] = _SKIP
                    elif schema is None or schema.id == 0:
                        decoders[channel.id] = None
                    elif schema.name == RAW_IMAGE_SCHEMA_NAME:
                        decoders[channel.id] = _decode_raw_image
                    else:
                        decoders[channel.id] = _model_by_schema(schema.name).model_validate_json
                decode = decoders[channel.id]
                n += 1
                if decode is _SKIP:
                    continue
                if decode is None:
                    if include_raw:
                        yield Recorded(key, message.log_time, bytes(message.data))
                    continue
                try:
                    msg = decode(message.data)
                except (ValueError, KeyError, TypeError) as exc:  # ValidationError, DecodeError
                    raise RecordingError(f"{path}: message {message.sequence} on "
                                         f"{channel.topic}: {exc}") from None
                yield Recorded(key, message.log_time, msg)
        except RecordingError:
            raise
        except InvalidMagic as exc:
            raise RecordingError(f"{path}: not an MCAP file ({exc})") from None
        except Exception as exc:  # the mcap package raises bare errors on cut-off data too
            why = f"{type(exc).__name__}: {exc}".rstrip(": ")
            if summary is None:
                raise TruncatedRecording(
                    f"{path}: unfinished MCAP file, cut off after {n} messages ({why})",
                    n) from None
            raise RecordingError(f"{path}: damaged MCAP file after {n} messages ({why})"
                                 ) from None


__all__ = ["RecordConfig", "McapRecorder", "Received", "Recorded", "RecordingError",
           "TruncatedRecording", "record", "read_recording", "recording_root", "add_arguments",
           "run", "RAW_IMAGE_SCHEMA_NAME", "RAW_IMAGE_SCHEMA"]

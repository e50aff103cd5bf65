"""Wire encodings (docs/architecture.md, "Encodings").

Every message but images is JSON from a pydantic model, sent with ``Encoding.APPLICATION_JSON``
so any Zenoh client can read it. Images are raw pixels (``rgb8``, or ``mono16`` depth in
millimetres) with the JSON :class:`~protocol.messages.ImageHeader` as the sample's attachment.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import zenoh
from pydantic import BaseModel, ValidationError

from .messages import ImageHeader

M = TypeVar("M", bound=BaseModel)

MAX_JSON_BYTES = 256 * 1024
"""Largest JSON message accepted; the biggest real one (a laser scan) is about 10 kB."""

JSON = zenoh.Encoding.APPLICATION_JSON
RGB8 = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("rgb8")
MONO16 = zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("mono16")


class DecodeError(ValueError):
    """A received payload is not a valid message; ``reason`` is short and loggable."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def encode(msg: BaseModel) -> bytes:
    """Serialize a model to JSON bytes."""
    return msg.model_dump_json().encode()


def decode(model: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Parse and validate JSON bytes as ``model``; raise :class:`DecodeError` with the reason."""
    if len(payload) > MAX_JSON_BYTES:
        raise DecodeError(f"payload of {len(payload)} bytes exceeds {MAX_JSON_BYTES}")
    try:
        return model.model_validate_json(bytes(payload))
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "message"
        raise DecodeError(
            f"{model.__name__}: {where}: {first.get('msg', 'invalid')} ({exc.error_count()} errors)"
        ) from None


JSON_COMPATIBLE = frozenset({str(JSON), "text/json", str(zenoh.Encoding.ZENOH_BYTES)})
"""Encodings a JSON message may arrive with: ours, and the default of clients that set none
(``zenoh put`` of the zenoh-cli package sends ``zenoh/bytes``); the content is validated anyway."""


def check_json_encoding(encoding: str) -> None:
    """Raise :class:`DecodeError` unless ``encoding`` may carry a JSON message."""
    if encoding.split(";", 1)[0] not in JSON_COMPATIBLE:
        raise DecodeError(f"encoding {encoding!r} is not {JSON}")


def decode_json(model: type[M], payload: bytes, encoding: str) -> M:
    """Check that ``encoding`` may carry JSON, then parse and validate ``payload``."""
    check_json_encoding(encoding)
    return decode(model, payload)


def decode_sample(model: type[M], sample: zenoh.Sample) -> M:
    """Decode a JSON sample, checking its encoding too."""
    return decode_json(model, sample.payload.to_bytes(), str(sample.encoding))


def put_json(session: zenoh.Session | zenoh.Publisher, key: str | None, msg: BaseModel) -> None:
    """Publish ``msg`` as JSON on ``key`` (or on a declared publisher when ``key`` is None)."""
    if isinstance(session, zenoh.Publisher):
        session.put(encode(msg), encoding=JSON)
    else:
        assert key is not None
        session.put(key, encode(msg), encoding=JSON)


def encode_image(header: ImageHeader, pixels: np.ndarray) -> tuple[bytes, bytes]:
    """Return (payload, attachment) for an image; checks shape and dtype against the header."""
    want = (header.height, header.width, 3) if header.encoding == "rgb8" else (
        header.height, header.width)
    dtype = np.uint8 if header.encoding == "rgb8" else np.dtype("<u2")
    if pixels.shape != want or pixels.dtype != dtype:
        raise ValueError(
            f"{header.encoding} image must be {want} {np.dtype(dtype)}, "
            f"got {pixels.shape} {pixels.dtype}"
        )
    return np.ascontiguousarray(pixels).tobytes(), encode(header)


@dataclass(frozen=True)
class Image:
    """A decoded image: header and pixels (``HxWx3 uint8`` or ``HxW uint16`` mm)."""

    header: ImageHeader
    pixels: np.ndarray


def decode_image(payload: bytes, attachment: bytes | None) -> Image:
    """Parse an image sample; raise :class:`DecodeError` if header and payload disagree."""
    if attachment is None:
        raise DecodeError("image without header attachment")
    header = decode(ImageHeader, attachment)
    if len(payload) != header.nbytes:
        raise DecodeError(f"image payload is {len(payload)} bytes, header says {header.nbytes}")
    if header.encoding == "rgb8":
        pixels = np.frombuffer(payload, np.uint8).reshape(header.height, header.width, 3)
    else:
        pixels = np.frombuffer(payload, np.dtype("<u2")).reshape(header.height, header.width)
    return Image(header, pixels)


def put_image(session: zenoh.Session, key: str, header: ImageHeader, pixels: np.ndarray, *,
              block: bool = False) -> None:
    """Publish an image: raw pixels as the payload, the JSON header as the attachment.

    ``block``: wait for room in a full transmission queue instead of dropping the image
    (Zenoh's default for a put), as the sim does in lockstep."""
    payload, attachment = encode_image(header, pixels)
    cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    session.put(key, payload, encoding=RGB8 if header.encoding == "rgb8" else MONO16,
                attachment=attachment, congestion_control=cc)

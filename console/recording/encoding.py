"""Each topic's message encoding in a recording, and the payloads decoded back from either.

Camera images are Foxglove's ``foxglove.CompressedImage`` in protobuf: the
JPEG's bytes as they are, where JSON needs them in base64 (a third more
bytes before compression, and an encode and a decode per image). Measured
on this machine for a 1280x720 image of 220 kB (scripts/recording_scale.py
repeats it in the benchmark): JSON + base64 took 1.2 ms to write and 1.2 ms
to read back with the zstd chunks, protobuf 0.3 ms and 0.03 ms, at the same
size on disk (zstd wins the base64 back). The other topics are small and
stay JSON (Foxglove's JSON schemas, or the console's own). Recordings made
before, with JSON images, read as they did: the decoders go by the
channel's encoding.
"""

from __future__ import annotations

import base64
import json

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.descriptor_pb2 import FileDescriptorSet

JSON = "json"
PROTOBUF = "protobuf"


def file_descriptor_set(file: FileDescriptor) -> bytes:
    """The schema of a protobuf message for MCAP: its .proto file and every file it imports, as a
    serialized FileDescriptorSet (what Foxglove and mcap's protobuf decoder read)."""
    files = FileDescriptorSet()
    seen: set[str] = set()

    def add(descriptor: FileDescriptor) -> None:
        if descriptor.name in seen:
            return
        seen.add(descriptor.name)
        for dependency in descriptor.dependencies:
            add(dependency)
        descriptor.CopyToProto(files.file.add())

    add(file)
    return files.SerializeToString()


IMAGE_SCHEMA_NAME = CompressedImage.DESCRIPTOR.full_name
IMAGE_SCHEMA = file_descriptor_set(CompressedImage.DESCRIPTOR.file)


def encode_image(time_ns: int, jpeg: bytes, frame_id: str) -> bytes:
    image = CompressedImage(frame_id=frame_id, data=jpeg, format="jpeg")
    image.timestamp.FromNanoseconds(time_ns)
    return image.SerializeToString()


def image_taken_ns(encoding: str, data: bytes) -> int | None:
    """When a camera message's image was taken (its ``timestamp``, ns since the epoch), or None
    where it says none. The log time is when the console received it: a camera whose frames
    come late (the training mode's renders, some tenths of a second) says so here. ValueError
    where the message is not one."""
    if encoding == PROTOBUF:
        try:
            image = CompressedImage.FromString(data)
        except Exception as exc:  # protobuf's DecodeError
            raise ValueError(f"not a foxglove.CompressedImage: {exc}") from None
        return image.timestamp.ToNanoseconds() if image.HasField("timestamp") else None
    try:
        stamp = json.loads(data)["timestamp"]
        return int(stamp["sec"]) * 1_000_000_000 + int(stamp["nsec"])
    except (ValueError, KeyError, TypeError):
        return None


def image_jpeg(encoding: str, data: bytes) -> bytes:
    """The compressed image of a camera message, in either encoding. ValueError where the
    message is not one."""
    if encoding == PROTOBUF:
        try:
            return CompressedImage.FromString(data).data
        except Exception as exc:  # protobuf's DecodeError, and whatever a wrong message raises
            raise ValueError(f"not a foxglove.CompressedImage: {exc}") from None
    return _base64_field(data)


def renamed_frame(encoding: str, data: bytes, old: str, new: str) -> bytes:
    """A camera message (image or calibration, either encoding) with its ``frame_id`` ``old``
    renamed ``new``; any other message as it was. ValueError where it is not readable."""
    if encoding == PROTOBUF:
        try:
            image = CompressedImage.FromString(data)
        except Exception as exc:  # protobuf's DecodeError
            raise ValueError(f"not a foxglove.CompressedImage: {exc}") from None
        if image.frame_id != old:
            return data
        image.frame_id = new
        return image.SerializeToString()
    message = json_message(data)
    if message.get("frame_id") != old:
        return data
    return json.dumps({**message, "frame_id": new}).encode()


def serial_bytes(encoding: str, data: bytes) -> bytes:
    """The serial bytes of a /serial/raw message (JSON, base64). ValueError where malformed."""
    return _base64_field(data)


def json_message(data: bytes) -> dict:
    message = json.loads(data)
    if not isinstance(message, dict):
        raise ValueError("a JSON message is an object")
    return message


def _base64_field(data: bytes) -> bytes:
    try:
        return base64.b64decode(json_message(data)["data"], validate=True)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"no base64 'data' in the message: {exc!r}") from None

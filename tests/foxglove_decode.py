"""Foxglove messages decoded without Foxglove's SDK: protobuf from the schema's own FileDescriptorSet
(``google.protobuf``), JSON with ``json``. What an independent reader of a log or a WebSocket does."""

from __future__ import annotations

import json
from functools import lru_cache
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.json_format import MessageToDict


@lru_cache(maxsize=64)
def message_class(schema_name: str, schema_data: bytes) -> Any:
    """The protobuf message class named ``schema_name`` in the FileDescriptorSet ``schema_data``."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # add each file after its dependencies
        added = [fd for fd in pending if all(_has(pool, d) for d in fd.dependency)]
        assert added, f"unresolvable imports in {schema_name}: {[fd.name for fd in pending]}"
        for fd in added:
            pool.Add(fd)
            pending.remove(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def _has(pool: Any, name: str) -> bool:
    try:
        pool.FindFileByName(name)
    except KeyError:
        return False
    return True


def decode(schema_name: str, schema_encoding: str, schema_data: bytes, message_encoding: str,
           data: bytes) -> dict[str, Any]:
    """One message as a dict (protobuf fields by their JSON names, defaults included)."""
    if message_encoding == "json":
        assert schema_encoding == "jsonschema"
        json.loads(schema_data)
        out: dict[str, Any] = json.loads(data)
        return out
    assert (schema_encoding, message_encoding) == ("protobuf", "protobuf"), (schema_encoding, message_encoding)
    msg = message_class(schema_name, bytes(schema_data)).FromString(data)
    return MessageToDict(msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)


def stamp_ns(ts: dict[str, Any]) -> int:
    """ns of a decoded ``foxglove.Timestamp`` ({sec, nsec}; protobuf Timestamp as RFC 3339 text)."""
    if isinstance(ts, str):
        from google.protobuf.timestamp_pb2 import Timestamp

        t = Timestamp()
        t.FromJsonString(ts)
        return int(t.ToNanoseconds())
    return int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0))

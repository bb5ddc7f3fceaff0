"""The fast wire codec is the reference codec, only faster (issue 15, wire codec).

``blimp.wire.encode`` must give exactly ``encode_reference``'s bytes (the bytes every log so far holds),
and ``decode`` exactly ``decode_reference``'s message or error text, for representative messages,
hypothesis-generated ones, hostile payloads, and every message of a log written before the change
(tests/data/wire_v1.mcap: written by tests/data/make_wire_v1.py with the codec of commit 9c2ed05).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import typing
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_wire import SAMPLES

from blimp import wire
from blimp.flightlog import read_log

TYPES = sorted(wire.MESSAGE_TYPES.values(), key=lambda c: c.__name__)
OLD_LOG = Path(__file__).parent / "data" / "wire_v1.mcap"


def same_message(a: Any, b: Any) -> bool:
    """Equal field by field, NaN equal to NaN, floats equal to the bit (repr)."""
    return type(a) is type(b) and repr(dataclasses.astuple(a)) == repr(dataclasses.astuple(b))


def outcome(fn: Any, payload: Any) -> Any:
    try:
        return ("ok", repr(dataclasses.astuple(fn(payload))), type(fn(payload)).__name__)
    except wire.WireError as exc:  # (an object's address in the text differs from call to call)
        return ("error", re.sub(r"0x[0-9a-f]+", "0x", str(exc)))


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_representative_messages_encode_to_the_reference_bytes(msg: Any) -> None:
    data = wire.encode(msg)
    assert data == wire.encode_reference(msg)
    assert same_message(wire.decode(data), wire.decode_reference(data))


def test_an_old_log_decodes_and_re_encodes_to_its_recorded_bytes() -> None:
    with OLD_LOG.open("rb") as fh:
        log = read_log(fh)
    assert len(log) == 195
    kinds = set()
    for key, _, payload in log:
        msg = wire.decode(payload)
        kinds.add(type(msg))
        assert key.endswith("/" + msg.TOPIC)
        assert same_message(msg, wire.decode_reference(payload)), payload
        assert wire.encode(msg) == payload, payload
    assert len(kinds) == 15 and kinds <= set(TYPES)  # the 15 types of the contract of 9c2ed05, every one
    # the log holds the cases a fast JSON library writes differently: exponents and non-ASCII text
    raw = b"".join(log.payloads)
    assert b"e-05" in raw or b"e-06" in raw or b"e-07" in raw
    assert b"\\u2603" in raw


def floats() -> st.SearchStrategy[float]:
    return st.floats(allow_nan=True, allow_infinity=False) | st.sampled_from([1e-5, 1.5e-7, 1e16, 1e22, -0.0, 5e-324])


def value_of(tp: Any) -> st.SearchStrategy[Any]:
    if tp is float:
        return floats()
    if tp is int:
        return st.integers(min_value=-(2**63), max_value=2**63 - 1)
    if tp is str:
        return st.text(max_size=12)
    if tp is bool:
        return st.booleans()
    args = typing.get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        return st.lists(value_of(args[0]), max_size=4).map(tuple)
    return st.tuples(*(value_of(a) for a in args))


messages = st.sampled_from(TYPES).flatmap(
    lambda cls: st.fixed_dictionaries({f.name: value_of(typing.get_type_hints(cls)[f.name])
                                       for f in dataclasses.fields(cls)}).map(lambda kw: cls(**kw)))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(messages)
def test_generated_messages_encode_to_the_reference_bytes_and_decode_alike(msg: Any) -> None:
    try:
        data = wire.encode(msg)
    except wire.WireError:  # strings with lone surrogates and the like: refused the same way
        with pytest.raises(wire.WireError):
            wire.encode_reference(msg)
        return
    except UnicodeEncodeError:
        with pytest.raises(UnicodeEncodeError):
            wire.encode_reference(msg)
        return
    assert data == wire.encode_reference(msg)
    assert outcome(wire.decode, data) == outcome(wire.decode_reference, data)
    assert same_message(wire.decode(data), msg) or any(isinstance(v, float) and math.isnan(v)
                                                       for v in dataclasses.astuple(msg))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4), max_leaves=10)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cls=st.sampled_from(TYPES), data=st.data())
def test_hostile_payloads_get_the_reference_answer(cls: type, data: st.DataObject) -> None:
    body = json.loads(wire.encode_reference(SAMPLES[[type(m) for m in SAMPLES].index(cls)]))
    field = data.draw(st.sampled_from(sorted(body)))
    how = data.draw(st.sampled_from(["replace", "delete", "extra", "raw"]))
    if how == "replace":
        body[field] = data.draw(json_values)
    elif how == "delete":
        del body[field]
    elif how == "extra":
        body["surplus"] = 1
    payload = json.dumps(body, allow_nan=True).encode()
    if how == "raw":
        payload = data.draw(st.binary(max_size=60)) + payload[data.draw(st.integers(0, len(payload))):]
    assert outcome(wire.decode, payload) == outcome(wire.decode_reference, payload)


@pytest.mark.parametrize("payload", [
    b'{"_type":"SimClock","_v":1,"stamp_ns":18446744073709551616,"real_time_factor":1}',
    b'{"_type":"SimClock","_v":1,"stamp_ns":9223372036854775808,"real_time_factor":1}',
    b'{"_type":"SimClock","_v":1,"stamp_ns":1,"real_time_factor":1e400}',
    b'{"_type":"SimClock","_v":1,"stamp_ns":1,"real_time_factor":NaN}',
    b'{"_type":"SimClock","_v":1,"stamp_ns":1,"real_time_factor":18446744073709551616}',
    b'{"_type":"SimClock","_v":1,"stamp_ns":1,"stamp_ns":2,"real_time_factor":3}',
    b'{"_type":"OperatorCommand","_v":1,"stamp_ns":1,"operator":"\\ud800","action":"arm","argument":""}',
    b'\xef\xbb\xbf{"_type":"SimClock","_v":1,"stamp_ns":1,"real_time_factor":1}',
    '{"_type":"SimClock","_v":1,"stamp_ns":1,"real_time_factor":1}'.encode("utf-16"),
    b'{"_type":"SimClock","_v":true,"stamp_ns":1,"real_time_factor":1}',
    b'{"_type":"SimClock","_v":1,"stamp_ns":true,"real_time_factor":1}',
])
def test_edge_payloads_get_the_reference_answer(payload: bytes) -> None:
    assert outcome(wire.decode, payload) == outcome(wire.decode_reference, payload)
    assert outcome(wire.decode, bytearray(payload)) == outcome(wire.decode_reference, payload)


def test_the_fast_writer_is_trusted_only_where_it_writes_the_stdlib_bytes() -> None:
    """Every orjson output that differs from the stdlib's is caught by ``_same_as_stdlib`` (floats of every
    decade, random bit patterns, every BMP character); and the check is not vacuous."""
    import random
    import struct

    import orjson

    rng = random.Random(15)
    values: list[Any] = [float(f"{m}e{e}") for e in range(-320, 308) for m in (1.0, 2.5, 9.999999999999999)]
    values += [struct.unpack("d", rng.getrandbits(64).to_bytes(8, "little"))[0] for _ in range(20_000)]
    values = [v for v in values if math.isfinite(v)] + [chr(i) for i in range(0xD800)] + [2**63 - 1, -(2**63)]
    differ = 0
    for v in values:
        fast, ref = orjson.dumps(v), json.dumps(v, separators=(",", ":"), allow_nan=False).encode()
        if fast != ref:
            differ += 1
            assert not wire._same_as_stdlib(fast), (v, fast, ref)
    assert differ > 1000
    assert wire._same_as_stdlib(orjson.dumps({"x": [0.0001, 1e16, 123.5, "armed"]}))

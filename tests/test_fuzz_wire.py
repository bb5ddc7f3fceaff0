"""Every ``blimp.wire`` decoder against hostile payloads: malformed JSON, wrong ``_type``/``_v``, NaN,
infinities and huge numbers, wrong field types, missing and unknown fields, huge payloads.

Each one must be refused with :class:`blimp.wire.WireError` whose text names the field at fault
(``Type.field``), and never with any other exception; valid payloads still round-trip.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import typing
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blimp import wire

TYPES = sorted(wire.MESSAGE_TYPES.values(), key=lambda c: c.__name__)


def sample_value(tp: Any, k: int = 0) -> Any:
    """A valid value of a wire field type."""
    if tp is int:
        return 1_000_000_007 + k
    if tp is float:
        return 1.25 + k
    if tp is str:
        return f"s{k}"
    if tp is bool:
        return True
    args = typing.get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        return (sample_value(args[0], k), sample_value(args[0], k + 1))
    return tuple(sample_value(a, k + i) for i, a in enumerate(args))


def sample(cls: type) -> Any:
    hints = typing.get_type_hints(cls)
    return cls(**{f.name: sample_value(hints[f.name], i) for i, f in enumerate(dataclasses.fields(cls))})


def body_of(cls: type) -> dict[str, Any]:
    return json.loads(wire.encode(sample(cls)))


def fields_of(cls: type) -> list[tuple[str, Any]]:
    hints = typing.get_type_hints(cls)
    return [(f.name, hints[f.name]) for f in dataclasses.fields(cls)]


def refused(payload: bytes, expected: type | None = None) -> str:
    """The WireError text for ``payload`` (fails the test if it decodes or raises anything else)."""
    try:
        wire.decode(payload, expected)
    except wire.WireError as exc:
        return str(exc)
    raise AssertionError(f"accepted: {payload[:200]!r}")


def dumps(body: dict[str, Any]) -> bytes:
    return json.dumps(body, allow_nan=True).encode()


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_valid_sample_round_trips(cls: type) -> None:
    msg = sample(cls)
    assert wire.decode(wire.encode(msg), cls) == msg


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_missing_unknown_and_wrongly_typed_fields_are_named(cls: type) -> None:
    name = cls.__name__
    for field, tp in fields_of(cls):
        b = body_of(cls)
        del b[field]
        assert f"missing field {field!r}" in refused(dumps(b))
        wrong_values: list[Any] = [{"x": 1}, "text" if tp is not str else 5, [1, "a"] if tp is not str else True]
        if tp is not float:
            wrong_values.append(None)
        if tp in (int, float):
            wrong_values.append(True)
        if tp is int:
            wrong_values.append(1.5)
        for bad in wrong_values:
            b = body_of(cls)
            b[field] = bad
            msg = refused(dumps(b))
            assert f"{name}.{field}" in msg, (field, bad, msg)
    b = body_of(cls)
    b["surplus_field"] = 1
    assert "surplus_field" in refused(dumps(b))


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_nan_infinite_and_huge_numbers_are_refused_naming_the_field(cls: type) -> None:
    name = cls.__name__
    for field, tp in fields_of(cls):
        numeric = tp in (int, float) or float in typing.get_args(tp) or any(
            float in typing.get_args(a) for a in typing.get_args(tp))
        if not numeric:
            continue
        raw = wire.encode(sample(cls))
        b = json.loads(raw)
        literals = ["NaN", "Infinity", "-Infinity", "1e400", "-1e999", "9" * 400, "-" + "9" * 30]
        for lit in literals:
            # put the literal where the field's first number is (a scalar, or the first element of a list)
            value = b[field]
            if isinstance(value, list):
                inner = value[0]
                text_value = ("[" + lit + "]") if not isinstance(inner, list) else ("[[" + lit + "]]")
            else:
                text_value = lit
            body = {k: v for k, v in b.items() if k != field}
            payload = json.dumps(body)[:-1] + f', "{field}": {text_value}}}'
            if tp is not int and lit == "-" + "9" * 30:
                continue  # a large but finite float is a valid float (for an integer it is beyond 64 bits)
            msg = refused(payload.encode())
            assert f"{name}.{field}" in msg, (field, lit, msg)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_wrong_type_and_version(cls: type) -> None:
    name = cls.__name__
    for bad_v in (0, 2, -1, "1", 1.0, True, None, [1], 2**70):
        b = body_of(cls)
        b["_v"] = bad_v
        msg = refused(dumps(b))
        assert name in msg and "version" in msg, msg
    b = body_of(cls)
    del b["_v"]
    assert "version None" in refused(dumps(b))
    for bad_t in ("Nope", "", None, 5, [name], {"a": name}, name.lower()):
        b = body_of(cls)
        b["_type"] = bad_t
        assert "unknown message type" in refused(dumps(b))
    other = next(c for c in TYPES if c is not cls)
    assert f"expected {other.__name__}, got {name}" in refused(wire.encode(sample(cls)), other)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_every_truncation_is_refused(cls: type) -> None:
    raw = wire.encode(sample(cls))
    for cut in range(len(raw)):
        assert refused(raw[:cut])


def test_malformed_and_huge_payloads() -> None:
    assert "not JSON" in refused(b"")
    assert "not JSON" in refused(b"\xff\xfe{}")
    assert "not JSON" in refused(b"{'single': 'quotes'}")
    assert "not a JSON object" in refused(b"[1, 2]")
    assert "not a JSON object" in refused(b"42")
    assert "1 MB" in refused(b" " * 1_000_001)
    assert "nested too deeply" in refused(b"[" * 200_000 + b"]" * 200_000)
    assert "not JSON" in refused(b'{"_type":"SimClock","_v":1,"stamp_ns":' + b"9" * 5000 + b',"real_time_factor":1}')
    assert "payload must be bytes" in refused("a str")  # type: ignore[arg-type]
    base = json.loads(wire.encode(sample(wire.ViconMarkers)))
    base["marker_names"] = ["m"] * 10_001
    assert "ViconMarkers.marker_names: list of 10001 items is too long" in refused(dumps(base))
    base = json.loads(wire.encode(sample(wire.OperatorCommand)))
    payload = json.dumps(base).replace('"s1"', '"\\ud800"').encode()
    assert "OperatorCommand.operator" in refused(payload)


def test_null_is_nan_only_in_float_fields() -> None:
    b = body_of(wire.AltimeterSample)
    b["distance_m"] = None
    assert math.isnan(wire.decode(dumps(b)).distance_m)


# ------------------------------------------------------------------------------------------------
# hypothesis: arbitrary bytes, arbitrary JSON, arbitrary values in every field

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=20)

HYP = settings(max_examples=800, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@HYP
@given(st.binary(max_size=400))
def test_random_bytes_only_raise_wire_error(data: bytes) -> None:
    with contextlib.suppress(wire.WireError):
        wire.decode(data)


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.text(max_size=10), json_values, max_size=6), st.sampled_from(TYPES))
def test_random_json_merged_into_a_valid_message(extra: dict[str, Any], cls: type) -> None:
    body = {**body_of(cls), **extra}
    try:
        wire.decode(dumps(body))
    except wire.WireError as exc:
        text = str(exc)
        named = any(k in text or repr(k) in text for k in extra)
        assert named or "unknown message type" in text or "version" in text, text


@settings(max_examples=1500, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(cls=st.sampled_from(TYPES), data=st.data())
def test_one_field_replaced_by_anything(cls: type, data: st.DataObject) -> None:
    fields = fields_of(cls)
    field, tp = data.draw(st.sampled_from(fields))
    value = data.draw(json_values)
    b = body_of(cls)
    b[field] = value
    try:
        msg = wire.decode(dumps(b))
    except wire.WireError as exc:
        assert f"{cls.__name__}.{field}" in str(exc), str(exc)
        return
    # accepted: then it must be a valid value of the field's type, and encode back
    decoded = getattr(msg, field)
    if tp is float:
        assert isinstance(decoded, float) and (math.isnan(decoded) or math.isfinite(decoded))
    wire.encode(msg)

"""How tests/data/wire_v1.mcap was written: the wire codec of commit 9c2ed05 (stdlib json), run from a
checkout of that commit (``PYTHONPATH=CHECKOUT python tests/data/make_wire_v1.py OUT``).

The test_wire samples, then 12 random messages of every type with floats of every magnitude from 1e-9 to
1e18 (the exponents a fast JSON library writes differently), NaN, and non-ASCII and escaped text.
"""

from __future__ import annotations

import dataclasses
import math
import random
import sys
import typing
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from test_wire import SAMPLES

from blimp import wire
from blimp.flightlog import FlightLogWriter

rng = random.Random(15)


def value(tp: Any) -> Any:
    if tp is int:
        return rng.randrange(-(2**62), 2**62)
    if tp is float:
        r = rng.random()
        if r < 0.1:
            return math.nan
        return 0.0 if r < 0.15 else rng.choice([-1, 1]) * 10 ** rng.uniform(-9, 18)
    if tp is str:
        return rng.choice(["pid", "armed", "op-1", "vicon", "opérateur ☃", 'a"b\\c/\n\t\x7f'])
    if tp is bool:
        return rng.random() < 0.5
    args = typing.get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(value(args[0]) for _ in range(rng.randrange(0, 4)))
    return tuple(value(a) for a in args)


def main(out: str) -> None:
    msgs: list[Any] = list(SAMPLES)
    for cls in sorted(wire.MESSAGE_TYPES.values(), key=lambda c: c.__name__):
        hints = typing.get_type_hints(cls)
        msgs += [cls(**{f.name: value(hints[f.name]) for f in dataclasses.fields(cls)}) for _ in range(12)]
    with open(out, "wb") as fh:
        w = FlightLogWriter(fh)
        for i, m in enumerate(msgs):
            w.record(wire.key("blimp1", m.TOPIC), wire.encode(m), 1_000_000_000 + i * 1_000_000)
        w.close()


if __name__ == "__main__":
    main(sys.argv[1])

"""``blimp bench wire``: the wire codec against fast JSON libraries, per message type, in one run.

For each message type of :mod:`blimp.wire` (the representative messages of the contract's tests, with the
floats a flight carries), the median time of:

* the whole codec: ``wire.encode_reference`` / ``wire.decode_reference`` (the definition: stdlib JSON
  and a field walk per value) and ``wire.encode`` / ``wire.decode`` (what the processes run);
* the JSON layer alone on the same body: stdlib ``json``, ``orjson`` and ``msgspec.json``, and whether
  each one's bytes equal the reference bytes.

Also, on 20,000 random floats of magnitudes 1e-9..1e18, how many each library writes differently from
the stdlib (the reason ``encode`` keeps the stdlib writer: the bytes of logs already written).
Ratios are against the reference measured in the same run (the machine is shared; absolute figures are
noisy).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

from blimp import wire

NAN = math.nan


def representative() -> list[Any]:
    """One message per wire type, with the values a flight carries (small floats included)."""
    return [
        wire.ViconMarkers(1_000_000_000, 7, ("front", "left", "right", "tail"),
                          ((1.0213, 2.5e-05, -3.114), (NAN, NAN, NAN), (0.5121, 0.2533, -1.0), (-1.2, 0.01, -1.5))),
        wire.ImuSample(2_000_000_000, (0.0123, -2.1e-05, 0.0311), (0.13, 0.21, -9.81)),
        wire.GpsFix(5_000, 4_800, 3, 47.397742, 8.545594, 490.0, (0.5, -0.25, 0.0), 1.2, 2.0, 11),
        wire.AltimeterSample(3_000, NAN, 0.2, 7.0),
        wire.MagnetometerSample(4_000, (0.21, 0.013, 0.43)),
        wire.StateEstimate(1, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0), (0.0, -0.29, 1.0), (0.0, 0.0, 0.01),
                           (NAN, NAN, NAN), (0.001, 0.001, 0.002), True, "vicon"),
        wire.Reference(2, "speed", 1.0, NAN, 0.0, 1.0, NAN, (NAN, NAN, NAN)),
        wire.ForceCommand(3, (0.5123, -0.1034, -1.8021), "pid", True),
        wire.VehicleAttitude(4, (0.0, -0.29, 1.0), (0.0, 0.0, 0.01)),
        wire.VehicleStatus(5, True, 0.4, True, 4, False, 12.1, 87.0, "armed", 120, 0, False),
        wire.OperatorTargets(6, "op-1", "replace", ((0.0, 0.0, -2.0), (3.0, 1.0, -2.5)), (NAN, 0.5)),
        wire.OperatorCommand(7, "op-1", "select_controller", "mpc"),
        wire.VehicleCommand(7, "arm", "operator op-1 armed"),
        wire.SupervisorStatus(8, "armed", "operator op-1 armed", "mpc", ("mpc", "pid"), ("pass", "warn"), True, 0.21,
                              0, 0.01, True, True, "op-1", (3.0, 1.0, -2.5), ((0.0, 0.0, -2.0),),
                              ((0.1, 0.0, -2.0), (0.2, 0.0, -2.0)), False),
        wire.SimClock(9, 60.0),
        wire.Advisory(10, ("wind_beyond_envelope", "off_reference"), "wind 2.1 m/s ...", 2.1, 2.2, NAN),
    ]


def _median_us(fn: Callable[[], Any], number: int, repeat: int) -> float:
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number * 1e6)
    return statistics.median(runs)


def run_wire_bench(number: int = 2000, repeat: int = 5) -> dict[str, Any]:
    import msgspec
    import orjson

    ms_enc = msgspec.json.Encoder()
    ms_dec = msgspec.json.Decoder()
    std_dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
    per_type: dict[str, Any] = {}
    for msg in representative():
        data = wire.encode_reference(msg)
        body = json.loads(data)
        t: dict[str, Any] = {
            "codec_encode_reference_us": _median_us(partial(wire.encode_reference, msg), number, repeat),
            "codec_encode_us": _median_us(partial(wire.encode, msg), number, repeat),
            "codec_decode_reference_us": _median_us(partial(wire.decode_reference, data), number, repeat),
            "codec_decode_us": _median_us(partial(wire.decode, data), number, repeat),
            "json_dumps_us": _median_us(partial(std_dumps, body), number, repeat),
            "orjson_dumps_us": _median_us(partial(orjson.dumps, body), number, repeat),
            "msgspec_encode_us": _median_us(partial(ms_enc.encode, body), number, repeat),
            "json_loads_us": _median_us(partial(json.loads, data), number, repeat),
            "orjson_loads_us": _median_us(partial(orjson.loads, data), number, repeat),
            "msgspec_decode_us": _median_us(partial(ms_dec.decode, data), number, repeat),
        }
        t["bytes"] = len(data)
        t["same_bytes"] = {"codec_encode": wire.encode(msg) == data, "orjson": orjson.dumps(body) == data,
                           "msgspec": ms_enc.encode(body) == data}
        t["encode_speedup"] = t["codec_encode_reference_us"] / t["codec_encode_us"]
        t["decode_speedup"] = t["codec_decode_reference_us"] / t["codec_decode_us"]
        per_type[type(msg).__name__] = t
    rng = random.Random(15)
    sample = [rng.choice((-1.0, 1.0)) * 10 ** rng.uniform(-9, 18) for _ in range(20_000)]
    ref = [json.dumps(v).encode() for v in sample]
    differ = {"orjson": sum(orjson.dumps(v) != r for v, r in zip(sample, ref, strict=True)),
              "msgspec": sum(ms_enc.encode(v) != r for v, r in zip(sample, ref, strict=True)),
              "codec_encode": 0}
    example = next(v for v, r in zip(sample, ref, strict=True) if orjson.dumps(v) != r)

    def total(k: str) -> float:
        return sum(t[k] for t in per_type.values())

    return {
        "per_type": per_type,
        "floats_written_differently_of_20000": differ,
        "example_float": {"value": repr(example), "json": json.dumps(example), "orjson": orjson.dumps(example).decode(),
                          "msgspec": ms_enc.encode(example).decode()},
        "sum_over_types_us": {k: total(k) for k in next(iter(per_type.values())) if k.endswith("_us")},
        "encode_speedup_all_types": total("codec_encode_reference_us") / total("codec_encode_us"),
        "decode_speedup_all_types": total("codec_decode_reference_us") / total("codec_decode_us"),
        "all_bytes_identical": all(t["same_bytes"]["codec_encode"] for t in per_type.values()),
        "number": number, "repeat": repeat,
    }


def format_report(r: dict[str, Any]) -> str:
    lines = ["wire codec, median us per message (reference = stdlib json + field walk, the bytes of every log)",
             f"{'type':18s} {'B':>4s} | {'enc ref':>7s} {'enc':>6s} {'x':>5s} | "
             f"{'dec ref':>7s} {'dec':>6s} {'x':>5s} | "
             f"{'json.dumps':>10s} {'orjson':>6s} {'msgspec':>7s} same-bytes(o/m) | {'json.loads':>10s} {'orjson':>6s} "
             f"{'msgspec':>7s}"]
    for name, t in r["per_type"].items():
        sb = t["same_bytes"]
        lines.append(
            f"{name:18s} {t['bytes']:4d} | {t['codec_encode_reference_us']:7.2f} {t['codec_encode_us']:6.2f} "
            f"{t['encode_speedup']:5.1f} | {t['codec_decode_reference_us']:7.2f} {t['codec_decode_us']:6.2f} "
            f"{t['decode_speedup']:5.1f} | {t['json_dumps_us']:10.2f} {t['orjson_dumps_us']:6.2f} "
            f"{t['msgspec_encode_us']:7.2f} {'y' if sb['orjson'] else 'N'}/{'y' if sb['msgspec'] else 'N'}"
            f"{'':10s} | {t['json_loads_us']:10.2f} {t['orjson_loads_us']:6.2f} {t['msgspec_decode_us']:7.2f}")
    s = r["sum_over_types_us"]
    lines.append(f"all types: encode {s['codec_encode_reference_us']:.1f} -> {s['codec_encode_us']:.1f} us "
                 f"({r['encode_speedup_all_types']:.1f}x), decode {s['codec_decode_reference_us']:.1f} -> "
                 f"{s['codec_decode_us']:.1f} us ({r['decode_speedup_all_types']:.1f}x); codec bytes identical to the "
                 f"reference: {'yes' if r['all_bytes_identical'] else 'NO'}")
    d, e = r["floats_written_differently_of_20000"], r["example_float"]
    lines.append(f"floats written differently from stdlib json (of 20000, 1e-9..1e18): orjson {d['orjson']}, "
                 f"msgspec {d['msgspec']} (e.g. {e['json']} -> orjson {e['orjson']}, msgspec {e['msgspec']}): "
                 "so the writer stays the stdlib's; the decoder parses with orjson")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    r = run_wire_bench(number=300 if args.quick else 2000, repeat=3 if args.quick else 5)
    print(format_report(r))  # noqa: T201 - the benchmark's output
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=1))
    print(f"wrote {out}")  # noqa: T201
    return 0 if r["all_bytes_identical"] else 1

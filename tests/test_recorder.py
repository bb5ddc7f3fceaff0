"""The recorder's writer with the ground station's schemas, and ``blimp log info`` / ``salvage`` on files
(the sans-I/O writer, reader, salvage and replay plan are tested in test_flightlog.py)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest
from test_flightlog import T0, _crash_log, read_back, wire_samples

from blimp import wire
from commands import main as blimp_main
from gcs import log_cli
from gcs.recorder import McapRecorder

S = 1_000_000_000


# ------------------------------------------------------------------------------------------------
# salvage and info on files


def _salvage_bytes(data: bytes, tmp_path: Path, name: str) -> tuple[log_cli.SalvageResult, Path]:
    src, dst = tmp_path / f"{name}.mcap", tmp_path / f"{name}-salvaged.mcap"
    src.write_bytes(data)
    return log_cli.salvage(src, dst), dst


def test_salvage_of_a_complete_file_copies_everything(tmp_path: Path) -> None:
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    samples = wire_samples("b1", 3)
    for n, (k, p) in enumerate(samples):
        rec.write(k, p, T0 + n)
    rec.write("blimp/b1/gcs/force_cmd", samples[-1][1], T0 + 99, replay=True)
    rec.close()
    res, out = _salvage_bytes(buf.getvalue(), tmp_path, "complete")
    assert res.input_complete and res.messages == len(samples) + 1 and res.stopped_because is None
    _, got = read_back(out.read_bytes())
    assert got[-1][4].metadata == {"replay": "1"}  # channel metadata survives


def test_info_on_a_complete_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    samples = wire_samples("b1", 11)
    for n, (k, p) in enumerate(samples):
        rec.write(k, p, T0 + (n // len(wire.MESSAGE_TYPES)) * S // 10)  # 11 rounds over 1 s
    rec.close()
    path = tmp_path / "ok.mcap"
    path.write_bytes(buf.getvalue())
    assert blimp_main(["log", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "complete" in out and f"messages: {len(samples)} on {len(wire.MESSAGE_TYPES)} channels" in out
    for cls in wire.MESSAGE_TYPES.values():
        line = next(ln for ln in out.splitlines() if wire.key("b1", cls.TOPIC) + " " in ln)  # type: ignore[attr-defined]
        assert f"{cls.__name__} (jsonschema) / json" in line and " 11 " in line
    assert "2023-11-14T22:13:20.000Z" in out and "duration: 1.000 s" in out
    info = log_cli.read_info(path)
    assert info.source == "summary" and info.messages == len(samples)
    assert blimp_main(["log", "info", "--json", str(path)]) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["complete"] is True and body["messages"] == len(samples)


def test_info_on_a_truncated_file_says_so_and_summarises_what_a_stream_read_recovers(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, crashed, flush_ends = _crash_log(duration_s=3.5)
    path = tmp_path / "cut.mcap"
    path.write_bytes(crashed[:flush_ends[-2] + 50])  # 50 bytes into the chunk of the last flush
    assert blimp_main(["log", "info", str(path)]) == 1
    out = capsys.readouterr().out
    assert "TRUNCATED" in out and "a streaming read recovers" in out and "blimp log salvage" in out
    info = log_cli.read_info(path)
    assert not info.complete and info.source == "stream" and info.duration_s >= 2.0
    assert info.readable_bytes == flush_ends[-2] and "incomplete" in (info.stopped_because or "")


@pytest.mark.parametrize(("content", "message"), [
    (b"", "empty file"),
    (b"hello, this is not a log\n" * 10, "not an MCAP file"),
    (b"\x89MC", "cut inside the MCAP magic"),
    (b"PK\x03\x04" + bytes(200), "not an MCAP file"),
])
def test_info_and_salvage_refuse_foreign_and_empty_files(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         content: bytes, message: str) -> None:
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    assert blimp_main(["log", "info", str(path)]) == 2
    assert message in capsys.readouterr().err
    assert blimp_main(["log", "salvage", str(path), str(tmp_path / "out.mcap")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out.mcap").exists()


def test_info_on_missing_file_and_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert blimp_main(["log", "info", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert blimp_main(["log", "info", str(tmp_path)]) == 2
    assert "not a regular file" in capsys.readouterr().err


def test_salvage_cli_reports_recovered_messages_and_span(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _, crashed, _ = _crash_log(duration_s=2.5)
    src, dst = tmp_path / "crash.mcap", tmp_path / "fixed.mcap"
    src.write_bytes(crashed)
    assert blimp_main(["log", "salvage", str(src), str(dst)]) == 0
    out = capsys.readouterr().out
    assert "was truncated" in out and "recovered" in out and "spanning 2.000 s" in out
    assert blimp_main(["log", "salvage", str(src), str(dst)]) == 2  # never overwrites without --force
    assert "exists" in capsys.readouterr().err
    assert blimp_main(["log", "info", str(dst)]) == 0


def test_foxglove_topics_get_their_well_known_schema_names() -> None:
    from gcs import foxglove

    est = wire.StateEstimate(1_500_000_000, (1.0, 2.0, -3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.5), (0.0, 0.0, 0.0),
                             (math.nan,) * 3, (0.01,) * 3, True, "vicon")
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    rec.write(wire.key("b1", foxglove.POSE_TOPIC), foxglove.pose_in_frame(est), 1)
    rec.write(wire.key("b1", foxglove.TRANSFORMS_TOPIC), foxglove.frame_transforms(est), 2)
    rec.write(wire.key("b1", foxglove.SCENE_TOPIC), foxglove.scene_update(1), 3)
    rec.close()
    summary, msgs = read_back(buf.getvalue())
    names = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert names == {wire.key("b1", t): n for t, n in foxglove.TOPICS.items()}
    for s in summary.schemas.values():
        assert s.encoding == "jsonschema" and json.loads(s.data)["type"] == "object"
    assert rec.stats.unknown_type_messages == 0 and len(msgs) == 3


# ------------------------------------------------------------------------------------------------
# --out-dir: a new timestamped file at every start (docker-compose's recorder service)


def test_timestamped_path_takes_the_first_free_name(tmp_path: Path) -> None:
    import datetime as dt

    from gcs.recorder import timestamped_path

    when = dt.datetime(2026, 12, 21, 22, 5, 9, tzinfo=dt.UTC)
    d = tmp_path / "logs" / "new"  # made when missing
    first = timestamped_path(d, when)
    assert first == d / "flight-20261221-220509.mcap" and d.is_dir()
    first.write_bytes(b"the last flight")
    second = timestamped_path(d, when)
    assert second.name == "flight-20261221-220509-2.mcap"
    second.touch()
    assert timestamped_path(d, when).name == "flight-20261221-220509-3.mcap"
    assert first.read_bytes() == b"the last flight"
    with pytest.raises(FileExistsError, match="is not a directory"):
        timestamped_path(first, when)


def test_record_out_dir_never_overwrites_and_refuses_force(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from conftest import free_tcp_port

    from gcs.recorder import run_recorder

    logs = tmp_path / "logs"
    argv = ["log", "record", "--out-dir", str(logs), "--duration", "0.2", "--no-foxglove",
            "--listen", f"tcp/127.0.0.1:{free_tcp_port()}"]
    assert blimp_main(argv) == 0
    assert blimp_main(argv) == 0  # a restart (within the same second, most likely)
    files = sorted(logs.glob("flight-*.mcap"))
    assert len(files) == 2 and all(f.stat().st_size > 0 for f in files), files
    assert all(f.name.startswith("flight-20") for f in files)
    sizes = [f.stat().st_size for f in files]
    assert blimp_main([*argv, "--force"]) == 2
    assert "--force cannot be used with --out-dir" in capsys.readouterr().err
    assert [f.stat().st_size for f in sorted(logs.glob("flight-*.mcap"))] == sizes
    with pytest.raises(SystemExit):  # --out and --out-dir are exclusive, one is required
        blimp_main(["log", "record", "--out", str(tmp_path / "a.mcap"), "--out-dir", str(logs)])
    with pytest.raises(FileExistsError, match="exists; choose another --out or pass --force"):
        run_recorder("blimp1", files[0], listen=[f"tcp/127.0.0.1:{free_tcp_port()}"], duration_s=0.1)
    assert [f.stat().st_size for f in sorted(logs.glob("flight-*.mcap"))] == sizes

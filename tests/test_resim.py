"""Re-simulation: a logged flight's inputs through a controller, offline (``blimp replay --resim``)."""

from __future__ import annotations

import io
import subprocess
from pathlib import Path

from conftest import blimp_command
from mcap.reader import SeekingReader
from test_station import Flight

from blimp import wire
from blimp.flightlog import RecordedLog, load_log
from gcs.recorder import McapRecorder
from gcs.resim import RESIM_TOPIC, resimulate

VID = "blimp1"


def _recorded_flight(tmp_path: Path, controllers: tuple[str, ...]) -> Path:
    """Fly the closed loop (plant + station, lockstep), recording what a live recorder would: every input
    and every output of the station on its key, in arrival order."""
    f = Flight(controllers)
    rows: list[tuple[int, str, bytes]] = []
    seq = [0]

    def log(topic: str, msg: object) -> None:
        seq[0] += 1
        rows.append((seq[0], wire.key(VID, topic), wire.encode(msg)))

    on_vicon, on_status, tick = f.st.on_vicon, f.st.on_vehicle_status, f.st.tick
    on_cmd, on_tgt = f.st.on_command, f.st.on_targets

    def vicon(m: wire.ViconMarkers, rx: int, replay: bool = False) -> None:
        log(wire.ViconMarkers.TOPIC, m)
        on_vicon(m, rx, replay)

    def status(m: wire.VehicleStatus, rx: int, replay: bool = False) -> None:
        log(wire.VehicleStatus.TOPIC, m)
        on_status(m, rx, replay)

    def ticked(now: int) -> list:
        outs = tick(now)
        for topic, msg in outs:
            if topic.startswith(("gcs/",)):
                log(topic, msg)
        return outs

    def command(m: wire.OperatorCommand, rx: int, replay: bool = False) -> list:
        log(wire.OperatorCommand.TOPIC, m)
        return on_cmd(m, rx, replay)

    def targets(m: wire.OperatorTargets, rx: int, replay: bool = False) -> list:
        log(wire.OperatorTargets.TOPIC, m)
        return on_tgt(m, rx, replay)

    for name, fn in {"on_vicon": vicon, "on_vehicle_status": status, "tick": ticked, "on_command": command,
                     "on_targets": targets}.items():
        setattr(f.st, name, fn)  # the recorder's view: every input and output in arrival order
    f.arm([(0.0, 0.0, -1.5), (1.5, 0.0, -1.5)], [0.0, 0.0])
    f.run(25.0)
    path = tmp_path / "flight.mcap"
    with path.open("wb") as fh:
        rec = McapRecorder(fh)
        for n, key, payload in rows:
            rec.write(key, payload, n)
        rec.close()
    return path


def test_resim_with_the_flown_controller_reproduces_the_recorded_commands(tmp_path: Path) -> None:
    path = _recorded_flight(tmp_path, ("pid",))
    same = resimulate(load_log(path), "pid")
    assert same.recorded_commands > 200 and same.matched >= same.recorded_commands - 2
    # same inputs, same law: nearly the same commands. Not bit-identical: the resim stamps operator commands
    # and ticks on the sensor clock (the period's last VICON frame, 10 ms before the live tick), which
    # shifts the guidance's demand program by 10 ms (measured: RMS 0.06-0.10 N, max 0.35 N per axis)
    assert max(same.rms_diff_n) < 0.2 and max(same.max_diff_n) < 0.6, same.summary()
    assert any("-> armed" in t for t in same.transitions)
    other = resimulate(load_log(path), "mpc")
    assert other.matched >= other.recorded_commands - 2
    assert 0.01 < max(other.rms_diff_n) < 5.0, other.summary()  # another law: other, bounded commands
    assert all(abs(v) <= 5.0 for _, c in other.commands for v in c.force_body_n)
    assert {c.controller for _, c in other.commands} == {"mpc"}


def test_blimp_replay_resim_writes_the_commands_beside_the_recorded_ones(tmp_path: Path) -> None:
    path = _recorded_flight(tmp_path, ("pid",))
    out = tmp_path / "resim.mcap"
    res = subprocess.run([*blimp_command(), "replay", str(path), "--resim", "--controller", "smc", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "resim of blimp1 with smc" in res.stdout and f"to {out}" in res.stdout
    with out.open("rb") as fh:
        reader = SeekingReader(fh)
        topics: dict[str, int] = {}
        for _, ch, _m in reader.iter_messages():
            topics[ch.topic] = topics.get(ch.topic, 0) + 1
    n_rec = topics[wire.key(VID, wire.ForceCommand.TOPIC)]
    n_resim = topics[wire.key(VID, RESIM_TOPIC)]
    assert n_rec > 200 and abs(n_resim - n_rec) <= 3
    missing = subprocess.run([*blimp_command(), "replay", str(path), "--resim"], capture_output=True, text=True,
                             timeout=60)
    assert missing.returncode == 2 and "--controller" in missing.stderr


def test_resim_refuses_a_log_of_several_vehicles() -> None:
    buf = io.BytesIO()
    rec = McapRecorder(buf)
    for n, vid in enumerate(("a", "b")):
        rec.write(wire.key(vid, wire.ImuSample.TOPIC), wire.encode(wire.ImuSample(n, (0.0,) * 3, (0.0,) * 3)), n)
    rec.close()
    log = RecordedLog([wire.key("a", "x"), wire.key("b", "x")], [0, 1], [b"{}", b"{}"], [0, 1])
    try:
        resimulate(log, "pid")
    except ValueError as exc:
        assert "exactly one vehicle" in str(exc)
    else:
        raise AssertionError("a two-vehicle log was accepted")

"""Vehicle links (``blimp.links``): the URL grammar, the stream framer (split, merged, noise, corruption,
signing) on its own, and the TCP and serial links over loopback and a pseudo-terminal pair in-process."""

from __future__ import annotations

import contextlib
import os
import random
import socket
import time
import tty

import pytest
from conftest import free_tcp_port, wait_for
from pymavlink.dialects.v20 import common as M  # noqa: N812 - MAVLink's own constant names read best

from blimp import vehicle_link as vl
from blimp.links import (
    MAX_FRAME,
    Link,
    SerialLink,
    StreamFramer,
    TcpClientLink,
    TcpServerLink,
    UdpLink,
    open_link,
    parse_link_url,
)
from studies.stream_relay import RADIO, StreamFaultCore, StreamFaultSpec

KEY = bytes(range(32))


def _frames(n: int = 20, signed: bool = False) -> list[bytes]:
    mav = M.MAVLink(None, 1, 1)
    if signed:
        vl.setup_signing(mav, KEY, 0, 1000)
    out = []
    for i in range(n):
        msg = (mav.heartbeat_encode(M.MAV_TYPE_AIRSHIP, 0, 0, 1, 3, 3) if i % 3 == 0 else
               vl.encode_force_setpoint(mav, i, 1, 1, ((i % 50) * 0.1, 0.0, -1.0)) if i % 3 == 1 else
               mav.statustext_encode(4, f"frame {i}".encode()))
        out.append(vl.pack(mav, msg))
    return out


def test_link_url_grammar_names_every_form() -> None:
    assert parse_link_url("serial:/dev/ttyUSB0:57600") == parse_link_url("serial:/dev/ttyUSB0:57600")
    u = parse_link_url("serial:/dev/ttyUSB0:57600")
    assert (u.mode, u.device, u.baud, u.stream) == ("serial", "/dev/ttyUSB0", 57600, True)
    assert parse_link_url("tcp://192.168.4.1:5760").host == "192.168.4.1"
    assert parse_link_url("tcpin:0.0.0.0:0").port == 0
    assert not parse_link_url("udpout:127.0.0.1:14540").stream
    for bad, why in (("tcp:host:0", "port must be in"), ("serial:/dev/ttyUSB0", "expected .*serial:DEVICE:BAUD"),
                     ("serial:/dev/ttyUSB0:57601", "baud rate 57601 is not one of"),
                     ("radio:/dev/x:57600", "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT")):
        with pytest.raises(ValueError, match=why):
            parse_link_url(bad)


def test_framer_reassembles_frames_split_at_every_byte_and_merged_in_one_read() -> None:
    frames = _frames()
    data = b"".join(frames)
    f = StreamFramer()
    out: list[bytes] = []
    for i in range(len(data)):
        out += f.feed(data[i:i + 1])
    assert out == frames and f.pending == 0
    f2 = StreamFramer()
    assert f2.feed(data) == frames  # all in one read
    assert f2.counters["noise_bytes"] == 0 and f2.counters["bad_frames"] == 0


def test_framer_resyncs_after_noise_and_a_false_header_does_not_swallow_good_frames() -> None:
    frames = _frames(12)
    # a false MAVLink 2 magic announcing a 255-byte payload, then good frames: pymavlink's parser drops the
    # whole announced length (several good frames); the framer loses only the noise
    noise = b"\xfd\xff\x00\x00\x17\x01\x01\x00\x00\x00" + b"\x55" * 7
    f = StreamFramer()
    out = f.feed(noise + b"".join(frames))
    assert out == frames
    assert f.counters["noise_bytes"] == len(noise) and f.counters["bad_frames"] >= 1
    pm = M.MAVLink(None, 1, 1)
    pm.robust_parsing = True
    parsed = [m for m in (pm.parse_buffer(noise + b"".join(frames)) or [])
              if not isinstance(m, M.MAVLink_bad_data | M.MAVLink_unknown)]
    assert len(parsed) < len(frames)  # why the framer exists


def test_framer_drops_a_corrupted_frame_and_keeps_its_neighbours() -> None:
    frames = _frames(9)
    damaged = bytearray(frames[4])
    damaged[len(damaged) // 2] ^= 0x40
    f = StreamFramer()
    out = f.feed(b"".join(frames[:4]) + bytes(damaged) + b"".join(frames[5:]))
    assert out == frames[:4] + frames[5:]
    assert f.counters["bad_frames"] == 1


def test_framer_keeps_signatures_so_signing_works_on_streams() -> None:
    frames = _frames(6, signed=True)
    f = StreamFramer()
    out = f.feed(b"\x00\xfe\x07garbage" + b"".join(frames))
    assert out == frames
    rx = M.MAVLink(None, 255, 190)
    dec = vl.DatagramDecoder(rx)
    vl.setup_signing(rx, KEY, 1, 0)
    assert [len(dec.decode(fr).messages) for fr in out] == [1] * 6  # signature checked, accepted
    unsigned = _frames(1)[0]
    assert [k for k, _ in dec.decode(f.feed(unsigned)[0]).errors] == ["unsigned"]  # the same rule as on UDP


def test_framer_through_the_radio_fault_core_loses_only_what_noise_hit() -> None:
    frames = _frames(600)
    core = StreamFaultCore(RADIO, seed=7)
    f = StreamFramer()
    out: list[bytes] = []
    t = 0.0
    for fr in frames:
        core.submit(fr, t)
        for chunk in core.due(t):
            out += f.feed(chunk)
        t += 0.005
    for chunk in core.due(t + 10.0):
        out += f.feed(chunk)
    sent = set(frames)
    assert all(o in sent for o in out)  # nothing invented: every frame out was sent, bytes intact
    assert out == [fr for fr in frames if fr in set(out)]  # in order
    got = set(out)
    # each noise burst or damaged byte costs at most the frame it fell in (the last few frames may still be
    # held behind a false header at the end of the input: a live stream flushes them with the next frames)
    lost = [i for i, fr in enumerate(frames[:-10]) if fr not in got]
    assert core.counters["noise_bursts"] > 10 and core.counters["bytes_corrupted"] > 3
    assert 0 < len(lost) <= core.counters["bytes_corrupted"] + core.counters["noise_bursts"]
    assert len(out) > 0.9 * len(frames)
    assert f.pending < MAX_FRAME


def test_stream_fault_core_splits_and_merges() -> None:
    core = StreamFaultCore(StreamFaultSpec(merge_window_s=0.05, max_chunk_bytes=5, chunk_gap_s=0.001), seed=1)
    core.submit(b"a" * 20, 0.0)
    core.submit(b"b" * 20, 0.01)
    assert core.due(0.04) == []  # held: merged with what comes in the window
    chunks = core.due(0.05) + core.due(1.0)
    assert b"".join(chunks) == b"a" * 20 + b"b" * 20 and max(map(len, chunks)) <= 5 and len(chunks) >= 8


def _recv_until(link: Link, n: int, timeout_s: float = 3.0) -> list[bytes]:
    got: list[bytes] = []

    def more() -> bool:
        link.wait_readable(0.02)
        got.extend(link.receive_all())
        return len(got) >= n

    wait_for(more, timeout_s, f"{n} frames")
    return got


def test_tcp_server_and_client_exchange_frames_and_reconnect_after_the_server_goes() -> None:
    port = free_tcp_port()
    server = TcpServerLink(parse_link_url(f"tcpin:127.0.0.1:{port}"))
    client = TcpClientLink(parse_link_url(f"tcp:127.0.0.1:{port}"))
    try:
        wait_for(lambda: (server.receive_all(), client.receive_all(), server.connected and client.connected)[-1],
                 3.0, "a TCP connection")
        frames = _frames(30)
        for fr in frames:
            client.send([fr[:5]])  # the framer sees split frames, the TCP stack merges them: both at once
            client.send([fr[5:]])
        assert _recv_until(server, len(frames)) == frames
        server.send(frames[:3])
        assert _recv_until(client, 3) == frames[:3]
        server.close()  # the vehicle goes away
        wait_for(lambda: (client.receive_all(), not client.connected)[-1], 3.0, "the client notices")
        assert client.counters["disconnects"] == 1
        client.send(frames[:2])
        assert client.counters["tx_dropped"] == 2  # nothing queued for a dead peer
        server = TcpServerLink(parse_link_url(f"tcpin:127.0.0.1:{port}"))  # it comes back on the same port
        wait_for(lambda: (server.receive_all(), client.receive_all(), client.connected and server.connected)[-1],
                 5.0, "the client reconnects")
        client.send(frames[:4])
        assert _recv_until(server, 4) == frames[:4]
        assert client.counters["connects"] == 2
    finally:
        client.close()
        server.close()


def test_tcp_server_takes_the_newest_client() -> None:
    server = TcpServerLink(parse_link_url("tcpin:127.0.0.1:0"))
    port = server.local_address[1]
    try:
        a = socket.create_connection(("127.0.0.1", port))
        wait_for(lambda: (server.receive_all(), server.connected)[-1], 3.0, "first client")
        b = socket.create_connection(("127.0.0.1", port))
        wait_for(lambda: (server.receive_all(), server.counters["connects"] == 2)[-1], 3.0, "second client")
        b.sendall(b"".join(_frames(3)))
        assert len(_recv_until(server, 3)) == 3
        a.settimeout(2.0)
        assert a.recv(10) == b""  # the older connection was closed
        a.close()
        b.close()
    finally:
        server.close()


def test_serial_link_over_a_pty_pair_reads_frames_and_survives_an_empty_read() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    link = open_link(f"serial:{os.ttyname(slave)}:57600")
    try:
        assert isinstance(link, SerialLink) and link.connected
        assert link.receive_all() == [] and link.connected  # a raw tty reads 0 bytes when idle: not an EOF
        frames = _frames(10)
        data = b"".join(frames)
        rng = random.Random(3)
        i = 0
        while i < len(data):  # the radio's chunks
            n = rng.randint(1, 17)
            os.write(master, data[i:i + n])
            i += n
            time.sleep(0.0005)
        assert _recv_until(link, len(frames)) == frames
        link.send(frames[:2])
        wait_for(lambda: link._out == bytearray(), 2.0, "written")
        time.sleep(0.05)
        assert os.read(master, 4096) == frames[0] + frames[1]
        # nobody reads the radio: once the tty's own buffer is full the link keeps at most 0.25 s of line
        # time (1440 bytes at 57600 baud) and drops whole frames beyond it, rather than lagging behind
        assert link.send_buffer_limit == 1440
        for _ in range(400):
            link.send(frames)
        assert link.counters["tx_dropped"] > 0 and len(link._out) <= 1440
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_opening_a_missing_serial_device_is_a_clear_error() -> None:
    with pytest.raises(OSError, match="cannot open serial port /dev/does-not-exist at 57600 baud"):
        open_link("serial:/dev/does-not-exist:57600")


def test_udp_link_reply_last_answers_only_the_last_sender() -> None:
    link = UdpLink(parse_link_url("udpin:127.0.0.1:0"), reply="last")
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for s in (a, b):
            s.sendto(b"x", link.local_address)
            wait_for(lambda: link.receive_all(), 2.0, "a datagram")
        assert [d[1] for d in link.destinations()] == [b.getsockname()[1]]
    finally:
        for s in (a, b):
            s.close()
        link.close()


def test_link_check_flies_over_a_serial_link_with_noise() -> None:
    """``blimp link-check`` on a pty pair: the test plays the vehicle (heartbeats and telemetry with noise
    between the frames); the check hears it and sends its arm command and force setpoints over the stream."""
    import threading

    from bridge.link_check import run_link_check

    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    vehicle = M.MAVLink(None, 1, 1)
    stop = threading.Event()
    seen = StreamFramer()
    uplink: list[bytes] = []

    def play_vehicle() -> None:
        rng = random.Random(2)
        t_ms = 0
        while not stop.wait(0.05):
            t_ms += 50
            out = vl.pack(vehicle, vehicle.heartbeat_encode(M.MAV_TYPE_AIRSHIP, 0, 1, 1, 3, 3))
            out += bytes(rng.randrange(256) for _ in range(rng.randint(0, 9)))  # line noise between frames
            out += vl.pack(vehicle, vehicle.local_position_ned_encode(t_ms, 0.0, 0.0, -0.5, 0.0, 0.0, 0.0))
            os.write(master, out)
            with contextlib.suppress(BlockingIOError):
                uplink.extend(seen.feed(os.read(master, 4096)))

    thread = threading.Thread(target=play_vehicle, daemon=True)
    thread.start()
    try:
        summary = run_link_check(f"serial:{os.ttyname(slave)}:57600", 1.0, 1.5, print_fn=lambda _: None)
    finally:
        stop.set()
        thread.join(2.0)
        os.close(master)
        os.close(slave)
    assert summary["received"] >= 30 and summary["final_altitude_m"] == pytest.approx(0.5)
    decoder = vl.DatagramDecoder(M.MAVLink(None, 1, 1))
    sent = [m.get_type() for fr in uplink for m in decoder.decode(fr).messages]
    assert "COMMAND_LONG" in sent and sent.count("SET_POSITION_TARGET_LOCAL_NED") >= 10

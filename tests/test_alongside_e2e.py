"""End to end: MAVProxy and MAVSDK watch a hover beside the station, through ``blimp demo --forward``.

The real stack (``blimp demo --headless --scenario hover``: router, recorder, emulator, bridge, gcs) flies a
hover while the bridge forwards the vehicle's MAVLink to two more ground stations, each on its own endpoint
(``--forward udpout:127.0.0.1:P``, PX4 SITL's GCS-link layout): the real MAVProxy (its own venv,
``/tmp/mavproxy-venv``) and the real MAVSDK client. Both read telemetry during the hover; MAVProxy's parameter
fetch completes at once (FTP declined by the vehicle, no timeouts) and says nothing spurious; MAVSDK's
disarm in flight and its mission download show the bridge's rules (the station alone arms and disarms) and
the vehicle's empty mission. Every process is stopped by PID (``processes`` fixture); every wait has a deadline.
"""

from __future__ import annotations

import asyncio
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_udp_port

pytestmark = pytest.mark.e2e
MAVPROXY = Path(os.environ.get("BLIMP_MAVPROXY", "/tmp/mavproxy-venv/bin/mavproxy.py"))
needs_mavproxy = pytest.mark.skipif(  # with CI=true a missing MAVProxy stops the session (conftest)
    not MAVPROXY.exists(),
    reason=f"MAVProxy not installed at {MAVPROXY} (python3 -m venv /tmp/mavproxy-venv && "
           "/tmp/mavproxy-venv/bin/pip install MAVProxy; or set BLIMP_MAVPROXY)")
SPURIOUS = re.compile(r"fence|FTP|timed? ?out|fail|error|denied|unknown|exception|traceback|link \d+ down|no link"
                      r"|lost|warning|bad|invalid|unsigned", re.I)
"""What MAVProxy must not say once it has found the vehicle (it said "fence breach" and "FTP: request timed out")."""
EXPECTED = re.compile(r"^(Received 15 parameters|Saved 15 parameters to \S+|Requested parameter list"
                      r"|\d+: GLOBAL_POSITION_INT \{.*\}|MANUAL> Mode MANUAL|AP: Armed|ARMED|Arming checks disabled"
                      r"|Got COMMAND_ACK: SET_MESSAGE_INTERVAL: ACCEPTED|Clean shutdown impossible, forcing an exit)$")
"""Everything MAVProxy may print once it has found the vehicle: the parameter fetches, the telemetry lines asked
for, the (only) mode, the vehicle's "Armed" STATUSTEXT, its own arming notices ("Arming checks disabled": the
vehicle has no ArduPilot ARMING_CHECK parameter), the vehicle's acceptance of a stream rate a ground station
beside it asked for (MAVSDK's, or MAVProxy's own: acks reach every peer, and MAVProxy prints each) and its
exit; anything else fails the test."""
PARAM_FETCH_DEADLINE_S = 5.0
"""From MAVProxy's "online system 1" to "Received 15 parameters" (FTP tried first, declined, then the list)."""


def _first(gen: Any, cond: Callable[[Any], bool], timeout_s: float) -> Any:
    async def inner() -> Any:
        async for v in gen:
            if cond(v):
                return v
        return None

    async def run() -> Any:
        try:
            return await asyncio.wait_for(inner(), timeout_s)
        finally:
            await gen.aclose()

    return run()


@needs_mavproxy
def test_mavproxy_and_mavsdk_watch_a_hover_beside_the_station(processes: Processes, tmp_path: Path) -> None:
    import mavsdk
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    mavsdk_log: list[str] = []

    def silence(level: Any, msg: str, file: Any, line: int) -> bool:
        mavsdk_log.append(f"{level} {msg}")
        return True  # keep MAVSDK's own logging off stdout

    mavsdk.log_subscribe(silence)
    mpx_port, sdk_port = free_udp_port(), free_udp_port()
    demo_dir = tmp_path / "demo"
    t_start = time.monotonic()
    demo = processes.start([*blimp_command(), "demo", "--headless", "--scenario", "hover", "--log-dir", str(demo_dir),
                            "--forward", f"udpout:127.0.0.1:{mpx_port}", "--forward", f"udpout:127.0.0.1:{sdk_port}"],
                           name="demo")
    # MAVProxy joins once the bridge forwards (a parameter request sent before any vehicle is heard is a
    # real FTP timeout: nobody answers it)
    processes.ready(demo, "bridge    pid", "the demo's bridge", timeout_s=120.0)
    state = tmp_path / "mavproxy-state"
    state.mkdir()
    mpx = processes.start(
        [str(MAVPROXY), f"--master=udpin:127.0.0.1:{mpx_port}", "--non-interactive", "--mav20",
         f"--state-basedir={state}", "--cmd=repeat add 4 param fetch; repeat add 1 status GLOBAL_POSITION_INT"],
        name="mavproxy", env={"HOME": str(tmp_path), "MAVLINK20": "1"}, cwd=tmp_path)
    results: dict[str, Any] = {}
    times: dict[str, float] = {}

    async def watch_mavproxy() -> None:  # when MAVProxy found the vehicle and when it had every parameter
        while "params" not in times:
            text = processes.log_text(mpx)
            now = time.monotonic()
            if "online" not in times and "online system 1" in text:
                times["online"] = now
            if "online" in times and "Received 15 parameters" in text.split("online system 1", 1)[1]:
                times["params"] = now
            await asyncio.sleep(0.05)

    def mpx_alts_mm() -> list[int]:
        return [int(a) for a in re.findall(r"GLOBAL_POSITION_INT \{.*?relative_alt : (-?\d+)", processes.log_text(mpx))]

    async def both() -> None:
        watcher = asyncio.create_task(watch_mavproxy())
        await mavsdk_client()
        await asyncio.wait_for(watcher, 30.0)
        deadline = time.monotonic() + 30.0  # MAVProxy's own view of the hover, and a second parameter fetch
        while not (processes.log_text(mpx).count("Received 15 parameters") >= 2 and max(mpx_alts_mm()) > 1500):
            assert time.monotonic() < deadline, processes.log_text(mpx)[-3000:]
            await asyncio.sleep(0.1)

    async def mavsdk_client() -> None:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{sdk_port}")
            system = await m.first_autopilot(timeout_s=60.0)
            assert system is not None, "MAVSDK found no autopilot through the forward endpoint"
            tel, act, mission = TelemetryAsync(system), ActionAsync(system), MissionRawAsync(system)
            results["armed"] = await _first(tel.subscribe_armed(), bool, 90.0)
            results["hover"] = await _first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 1.5, 90.0)
            try:  # the station alone disarms: the bridge refuses a peer's disarm in flight
                await act.disarm()
                results["disarm"] = "accepted"
            except ActionError as exc:
                results["disarm"] = exc.result.name
            results["mission"] = await mission.download_mission()
            results["after"] = await _first(tel.subscribe_position(), lambda p: True, 10.0)
            results["still_armed"] = await _first(tel.subscribe_armed(), lambda a: True, 10.0)

    asyncio.run(both())
    # all seen while hovering: stop MAVProxy first (the stack's own shutdown puts the vehicle in its
    # command-loss failsafe, a real STATUSTEXT MAVProxy would rightly print), then the demo
    Processes.stop(mpx)
    assert demo.poll() is None, "the hover ended before both peers had seen it"  # still flying its mission
    t_seen = time.monotonic()
    Processes.stop(demo)

    # MAVSDK read the hover and could not disarm it
    assert results["armed"] is True
    assert 1.5 < results["hover"].relative_altitude_m < 2.6
    assert results["disarm"] == "COMMAND_DENIED"  # at once: the bridge answers in the vehicle's name
    assert results["still_armed"] is True and results["after"].relative_altitude_m > 1.2
    assert list(results["mission"]) == []  # the vehicle's empty mission (MISSION_COUNT 0)
    assert any("bridge: arm/disarm only by the station" in ln for ln in mavsdk_log), mavsdk_log  # told why
    assert not [ln for ln in mavsdk_log if re.search(r"time ?out|error|not supported|retr|fail", ln, re.I)], mavsdk_log
    bridge_log = (demo_dir / "bridge.log").read_text()
    assert re.search(r"refused peer \(arming\): COMMAND_LONG from 245/190", bridge_log), bridge_log[-2000:]
    emulator_log = (demo_dir / "emulator.log").read_text()
    assert "plant_emulator.vehicle INFO armed" in emulator_log
    assert "plant_emulator.vehicle INFO disarmed" not in emulator_log  # nobody disarmed it

    # MAVProxy read telemetry at hover height, fetched its parameters at once, and said nothing spurious
    text = processes.log_text(mpx)
    lines = [ln.strip() for ln in text.splitlines()]
    online = next(i for i, ln in enumerate(lines) if ln.startswith("online system 1"))
    after = [ln for ln in lines[online + 1:] if ln and not ln.startswith("Unloading module")]
    assert not [ln for ln in after if SPURIOUS.search(ln)], text
    unexpected = [ln for ln in after if not EXPECTED.match(ln)]
    assert not unexpected, unexpected
    said = [ln for ln in lines if not ln.startswith("Unloading module")]  # its modules' names at exit
    assert not [ln for ln in said if "fence" in ln.lower() or "FTP" in ln], said  # from the start on
    assert 1500 < max(mpx_alts_mm()) < 2600  # mm: MAVProxy saw the hover at about 2 m
    fetched = [i for i, ln in enumerate(lines) if ln == "Received 15 parameters"]
    assert len(fetched) >= 2
    fetch_s = times["params"] - times["online"]
    assert fetch_s < PARAM_FETCH_DEADLINE_S, fetch_s  # with FTP unanswered it took > 10 s and two timeouts
    print(f"MAVProxy: parameters {fetch_s:.2f} s after it found the vehicle; MAVSDK disarm: {results['disarm']}; "  # noqa: T201
          f"both done {t_seen - t_start:.1f} s after the demo started")

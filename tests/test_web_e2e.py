"""The dashboard in a real browser (Debian Chromium + Playwright) against a real zenoh router.

One ``blimp web`` process and one browser are shared by the tests of this module (in file order):
the test plays the ground station, publishing estimates and supervisor status on the router and
checking what the dashboard publishes on operator/targets and operator/command.
"""

from __future__ import annotations

import io
import json
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
from conftest import Processes, blimp_command, free_tcp_port, wait_for
from web_browser import (
    browser_context,
    canvas_pixel_std,
    click_button,
    gui_input,
    have_browser,
    launch,
    open_dashboard,
    open_tab,
    panel_text,
)

from blimp import wire
from blimp.geodesy import ned_to_geodetic
from blimp.zenoh_session import open_session
from gcs.recorder import McapRecorder

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(bool(have_browser()), reason=have_browser() or "ok")]
VID = "webtest"


@dataclass
class FakeGcs:
    """The test's stand-in for the ground station: publishes estimates at 20 Hz and status on demand."""

    session: Any
    position_ned_m: tuple[float, float, float] = (2.0, -1.0, -1.5)
    received: list[Any] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)
    paused: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.pub_est = self.session.declare_publisher(wire.key(VID, wire.StateEstimate.TOPIC))
        self.pub_ss = self.session.declare_publisher(wire.key(VID, wire.SupervisorStatus.TOPIC))
        self.pub_pf = self.session.declare_publisher(wire.key(VID, wire.PreflightReport.TOPIC))
        self.session.declare_subscriber(wire.key(VID, "operator/**"),
                                        lambda s: self.received.append(wire.decode(s.payload.to_bytes())))
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.wait(0.02):  # 50 Hz, drifting on a 0.1 m circle so the scene changes
            if self.paused.is_set():
                continue
            a = time.monotonic() - t0
            n, e, d = self.position_ned_m
            self.pub_est.put(wire.encode(wire.StateEstimate(
                time.time_ns(), (n + 0.1 * math.cos(a), e + 0.1 * math.sin(a), d), (0.0, 0.0, 0.0),
                (0.0, 0.02, 0.4), (0.0, 0.0, 0.0), (0.4, 0.2, 0.0), (0.01,) * 3, True, "vicon")))

    def status(self, lock_holder: str = "", controller: str = "mpc",
               queue: tuple[tuple[float, float, float], ...] = ()) -> None:
        self.pub_ss.put(wire.encode(wire.SupervisorStatus(
            time.time_ns(), "disarmed", "waiting for arm", controller, ("mpc", "pid", "smc"),
            ("pass", "warn", "fail: unstable at 2 m/s"), True, 1.5, 0, 0.05, True, True, lock_holder,
            (math.nan,) * 3, queue, ((2.0, -1.0, -1.5), (2.5, -0.5, -1.6)), False)))

    def preflight(self, battery_pct: float, overridden_by: str = "") -> None:
        """A preflight report with the battery item failing at ``battery_pct``, the rest passing."""
        names = tuple(wire.PreflightCheck)
        results = tuple("fail" if n == "battery" else "pass" for n in names)
        measured = tuple(f"12.10 V, {battery_pct:.0f} %" if n == "battery" else "ok" for n in names)
        reasons = tuple(f"battery low: {battery_pct:.0f} % < 40 %" if n == "battery" else "fine" for n in names)
        self.pub_pf.put(wire.encode(wire.PreflightReport(
            time.time_ns(), tuple(map(str, names)), results, measured, ("-",) * len(names), reasons,
            tuple(n not in ("link", "estimator", "geofence", "controller_review") for n in names),
            tuple(overridden_by if n == "battery" else "" for n in names), bool(overridden_by),
            "failed, overridden: battery" if overridden_by else "failed: battery")))

    def operator_msgs(self, cls: type, action: str | None = None) -> list[Any]:
        return [m for m in list(self.received)
                if isinstance(m, cls) and (action is None or getattr(m, "action", None) == action)]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("web")
    zport, hport = free_tcp_port(), free_tcp_port()
    router = open_session("router", listen=[f"tcp/127.0.0.1:{zport}"])
    gcs = FakeGcs(router)
    procs = Processes(tmp)
    try:
        web = procs.start([*blimp_command(), "web", "--vehicle-id", VID, "--port", str(hport), "--connect",
                           f"tcp/127.0.0.1:{zport}", "--mode", "client", "--log-dir", str(tmp),
                           "--mission-dir", str(tmp / "missions")], name="web")
        wait_for(lambda: "web ready" in procs.log_text(web) or web.poll() is not None, 30, "web ready")
        assert web.poll() is None, procs.log_text(web)
        with browser_context(tmp / "profile-a") as (pw, ctx):
            yield {"pw": pw, "ctx": ctx, "page": ctx.new_page(), "url": f"http://127.0.0.1:{hport}", "gcs": gcs,
                   "tmp": tmp, "procs": procs, "web": web}
    finally:
        gcs.stop.set()
        procs.kill_all()
        router.close()


def test_page_loads_and_the_scene_renders(stack: dict[str, Any]) -> None:
    page = stack["page"]
    load_s = open_dashboard(page, stack["url"])
    wait_for(lambda: "healthy (vicon)" in panel_text(page), 20, "the estimate in the status panel")
    std = canvas_pixel_std(page)
    assert std > 5.0, f"canvas looks blank (grey-level std {std:.2f})"
    procs, web = stack["procs"], stack["web"]
    wait_for(lambda: "1 browsers, scene" in procs.log_text(web).splitlines()[-1], 10, "a status line with the browser")
    line = procs.log_text(web).splitlines()[-1]
    sent_hz = float(line.split("Hz (")[1].split(" Hz sent")[0])
    frame_ms = float(line.split("Hz sent, ")[1].split(" ms/frame")[0])
    print(json.dumps({"page_load_s": round(load_s, 2), "canvas_std": round(std, 1),  # noqa: T201
                      "scene_updates_sent_hz": sent_hz, "scene_frame_ms": frame_ms}))
    assert sent_hz > 0
    assert "LIVE: webtest" in panel_text(page)


def test_click_in_the_scene_sets_the_target(stack: dict[str, Any]) -> None:
    page, gcs = stack["page"], stack["gcs"]
    click_button(page, "Take control")
    wait_for(lambda: gcs.operator_msgs(wire.OperatorCommand, "take_lock"), 10, "take_lock on zenoh")
    gcs.status(lock_holder="operator-0")
    wait_for(lambda: "you (operator-0) hold control" in panel_text(page), 10, "the lock confirmed")
    open_tab(page, "Targets")
    alt = gui_input(page, "Target altitude (m)")
    alt.fill("2.5")
    alt.press("Enter")
    click_button(page, "Top view")  # straight down over the blimp at N 2, E -1
    time.sleep(0.5)  # the camera glides to the new view (no event to wait for)
    box = page.locator("canvas").first.bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    msgs = wait_for(lambda: gcs.operator_msgs(wire.OperatorTargets), 10, "operator/targets")
    m = msgs[-1]
    assert m.operator == "operator-0" and m.action == "replace" and len(m.points_ned_m) == 1
    n, e, d = m.points_ned_m[0]
    assert (n, e) == pytest.approx((2.0, -1.0), abs=0.3)
    assert d == pytest.approx(-2.5)


def test_outdoors_a_target_in_latitude_longitude_goes_out_in_ned_about_the_stations_home(stack: dict[str, Any]
                                                                                          ) -> None:
    page, gcs = stack["page"], stack["gcs"]
    home = (47.397742, 8.545594, 488.0)
    gcs.session.put(wire.key(VID, wire.NedOrigin.TOPIC),
                    wire.encode(wire.NedOrigin(time.time_ns(), *home, "vehicle", False)))
    wait_for(lambda: "47.397742, 8.545594, 488.0 m MSL (vehicle)" in panel_text(page), 10, "the home in the status")
    lat, lon, _ = ned_to_geodetic(3.0, -4.0, 0.0, *home)
    fields = page.locator('xpath=//label[normalize-space(text())="Target lat, lon (deg), alt (m)"]'
                          '/ancestor::div[contains(@class, "mantine-Flex-root")][1]//input[not(@type="hidden")]')
    for i, v in enumerate((f"{lat:.7f}", f"{lon:.7f}", "2")):
        fields.nth(i).fill(v)
        fields.nth(i).press("Enter")
    time.sleep(0.3)  # the typed values reach the server (no event to wait for)
    before = len(gcs.operator_msgs(wire.OperatorTargets))
    click_button(page, "Go to lat/lon")
    msgs = wait_for(lambda: gcs.operator_msgs(wire.OperatorTargets)[before:], 10, "operator/targets from lat/lon")
    n, e, d = msgs[-1].points_ned_m[0]
    assert (n, e, d) == pytest.approx((3.0, -4.0, -2.0), abs=0.02)  # 1e-7 degree typed: 1 cm


def test_estop_publishes_at_once(stack: dict[str, Any]) -> None:
    page, gcs = stack["page"], stack["gcs"]
    click_button(page, "E-STOP")
    m = wait_for(lambda: gcs.operator_msgs(wire.OperatorCommand, "estop"), 10, "estop on operator/command")[-1]
    assert m.operator == "operator-0"


def test_a_silent_estimator_greys_out_and_says_for_how_long(stack: dict[str, Any]) -> None:
    page, gcs = stack["page"], stack["gcs"]
    gcs.paused.set()
    try:
        wait_for(lambda: "s STALE" in panel_text(page), 10, "the estimate marked stale")
    finally:
        gcs.paused.clear()
    wait_for(lambda: "s STALE" not in panel_text(page), 10, "fresh again")


def test_controller_switch_publishes_select_controller(stack: dict[str, Any]) -> None:
    page, gcs = stack["page"], stack["gcs"]
    open_tab(page, "Control")
    gcs.status(lock_holder="operator-0")
    wait_for(lambda: "smc: fail: unstable" in panel_text(page), 10, "the controller review in the panel")
    page.get_by_label("Controller").click()
    page.get_by_role("option", name="pid", exact=True).click()
    m = wait_for(lambda: gcs.operator_msgs(wire.OperatorCommand, "select_controller"), 10, "select_controller")[-1]
    assert m.argument == "pid" and m.operator == "operator-0"


def test_the_queue_is_saved_as_a_mission_file_and_loaded_back(stack: dict[str, Any]) -> None:
    from blimp.mission_file import load_mission

    page, gcs, tmp = stack["page"], stack["gcs"], stack["tmp"]
    gcs.status(lock_holder="operator-0", queue=((2.0, -1.0, -1.5), (2.5, -0.5, -1.6)))
    open_tab(page, "Targets")
    wait_for(lambda: "N +2.50 E -0.50 alt 1.60" in panel_text(page), 30, "the station's queue in the panel")
    name = gui_input(page, "Mission file")
    name.fill("evening")
    name.press("Enter")
    click_button(page, "Save queue as mission")
    path = tmp / "missions" / "evening.toml"
    wait_for(path.is_file, 30, "the mission file written")
    assert [t.ned_m for t in load_mission(path).targets()] == [(2.0, -1.0, -1.5), (2.5, -0.5, -1.6)]
    path.write_text(path.read_text().replace("[2.5, -0.5, 1.6]", "[1.0, 1.0, 2.0]"))  # edited by hand
    before = len(gcs.operator_msgs(wire.OperatorTargets))
    click_button(page, "Load mission")
    m = wait_for(lambda: gcs.operator_msgs(wire.OperatorTargets)[before:], 30, "the loaded queue sent")[-1]
    assert (m.operator, m.action, m.points_ned_m) == ("operator-0", "replace", ((2.0, -1.0, -1.5), (1.0, 1.0, -2.0)))


def test_a_second_browser_sees_the_lock_and_cannot_command(stack: dict[str, Any]) -> None:
    gcs = stack["gcs"]
    ctx = launch(stack["pw"], stack["tmp"] / "profile-b")
    try:
        page = ctx.new_page()
        open_dashboard(page, stack["url"])
        wait_for(lambda: "control held by operator-0" in panel_text(page), 10, "the lock holder shown")
        assert page.get_by_role("button", name="Arm", exact=True).is_disabled()
        assert page.get_by_role("button", name="Take control").is_disabled() is False
        before = len(gcs.received)
        click_button(page, "Take control")
        wait_for(lambda: "control is held by operator-0" in panel_text(page), 10, "the refusal")
        box = page.locator("canvas").first.bounding_box()
        page.mouse.click(box["x"] + box["width"] / 3, box["y"] + box["height"] / 2)
        wait_for(lambda: "take control first" in panel_text(page), 10, "the click refused")
        assert [m for m in gcs.received[before:] if getattr(m, "operator", "") != "operator-0"] == []
    finally:
        ctx.close()


def test_preflight_table_and_the_override_button_of_a_failed_item(stack: dict[str, Any]) -> None:
    page, gcs = stack["page"], stack["gcs"]
    open_tab(page, "Control")
    gcs.status(lock_holder="operator-0")
    gcs.preflight(32.0)
    wait_for(lambda: "preflight: failed: battery" in panel_text(page), 10, "the preflight table")
    text = panel_text(page)
    assert "battery: battery low: 32 % < 40 %" in text and "12.10 V, 32 %" in text
    assert page.get_by_role("button", name="Override wind", exact=True).count() == 0 or \
        not page.get_by_role("button", name="Override wind", exact=True).is_visible()
    yes = page.get_by_role("button", name="Yes, override battery", exact=True)
    click_button(page, "Override battery")
    yes.last.wait_for(state="visible", timeout=20_000)
    assert "override it for the next arm" in panel_text(page).lower()
    yes.last.dispatch_event("click")
    m = wait_for(lambda: gcs.operator_msgs(wire.OperatorCommand, "override"), 10, "override on operator/command")[-1]
    assert (m.operator, m.argument) == ("operator-0", "battery")
    gcs.preflight(32.0, overridden_by="operator-0")
    wait_for(lambda: "(overridden by operator-0)" in panel_text(page), 10, "the override shown")
    btn = page.get_by_role("button", name="Override battery", exact=True)
    wait_for(lambda: btn.count() == 0 or not btn.first.is_visible(), 10, "the button gone once overridden")


def test_replay_moves_the_blimp_through_the_recorded_poses(stack: dict[str, Any]) -> None:
    page, gcs, tmp = stack["page"], stack["gcs"], stack["tmp"]
    path = tmp / "flight.mcap"
    buf = io.BytesIO()
    t0 = time.time_ns()
    with McapRecorder(buf) as rec:
        for i in range(31):  # 3 s, north -3 m -> +3 m at 1.5 m altitude
            t = t0 + i * 100_000_000
            est = wire.StateEstimate(t, (-3.0 + 0.2 * i, 1.0, -1.5), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                     (0.0, 0.0, 0.0), (math.nan,) * 3, (0.01,) * 3, True, "vicon")
            rec.write(wire.key(VID, wire.StateEstimate.TOPIC), wire.encode(est), t)
    path.write_bytes(buf.getvalue())
    open_tab(page, "Replay")
    field_ = gui_input(page, "Log file")
    field_.fill(str(path))
    field_.press("Enter")
    before = len(gcs.received)
    click_button(page, "Open replay")
    wait_for(lambda: "REPLAY: flight.mcap" in panel_text(page), 10, "the replay banner")
    seen: set[float] = set()

    def north_shown() -> float | None:
        text = panel_text(page)
        if "position\tN " not in text:
            return None
        value = float(text.split("position\tN ")[1].split()[0])
        seen.add(round(value, 1))
        return value

    wait_for(lambda: (north_shown() or -9) >= 2.9, 15, "the replayed blimp at the end of the log")
    assert min(seen) <= 0.0 and len(seen) >= 3, seen  # passed through intermediate poses
    # pause, seek back to 1.0 s on the timeline: the blimp shows north -1.0 m and stays there (a paused seek is
    # checked, not a playing one: on a loaded machine the browser may paint the 1 s below north 0 too late)
    click_button(page, "Play / pause")
    wait_for(lambda: "s, paused" in panel_text(page), 10, "the replay paused")
    timeline = gui_input(page, "Time (s)")
    timeline.fill("1")
    timeline.press("Enter")
    wait_for(lambda: "1.0 / 3.0 s, paused" in panel_text(page), 10, "the timeline at 1.0 s")
    wait_for(lambda: abs((north_shown() or 9) + 1.0) < 0.15, 10, "the blimp at the seek point")
    # and play on from there to the end of the log
    seen.clear()
    click_button(page, "Play / pause")
    wait_for(lambda: (north_shown() or -9) >= 2.9, 15, "the replayed blimp at the end of the log again")
    assert min(seen) < 0.0, seen
    open_tab(page, "Control")
    assert page.get_by_role("button", name="Arm", exact=True).is_disabled()
    assert gcs.received[before:] == []  # replay publishes nothing
    click_button(page, "Back to live")
    wait_for(lambda: "LIVE: webtest" in panel_text(page), 10, "back to live")

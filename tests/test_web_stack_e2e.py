"""The dashboard on the whole stack: emulator -> bridge -> gcs -> web, driven from Chromium.

A click in the scene sets a target that the ground station flies the emulated blimp to; the
controller switch takes effect in the supervisor; the e-stop puts it in "estop". Takes a dashboard
screenshot during the flight; with BLIMP_UPDATE_FIGURES=1 it becomes the README's
docs/figures/dashboard.png (otherwise it stays in the test's temp dir).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import REPO_ROOT, Processes, blimp_command, free_tcp_port, free_udp_port, wait_for
from web_browser import browser_context, click_button, gui_input, have_browser, open_dashboard, open_tab, panel_text

from blimp import wire
from blimp.zenoh_session import open_session

pytestmark = [pytest.mark.e2e, pytest.mark.skipif(bool(have_browser()), reason=have_browser() or "ok")]
VID = "webstack"
STARTUP_S = 120.0
FIGURE = REPO_ROOT / "docs" / "figures" / "dashboard.png"


class Bus:
    """The test's zenoh router, keeping the latest gcs messages and every operator message."""

    def __init__(self, port: int) -> None:
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.session = open_session("router", listen=[self.endpoint])
        self.latest: dict[str, Any] = {}
        self.operator: list[Any] = []
        self.subs = [self.session.declare_subscriber(f"blimp/{VID}/gcs/**", self._gcs),
                     self.session.declare_subscriber(f"blimp/{VID}/operator/**", self._op)]

    def _gcs(self, sample: Any) -> None:
        try:
            msg = wire.decode(sample.payload.to_bytes())
        except wire.WireError:
            return
        self.latest[type(msg).__name__] = msg

    def _op(self, sample: Any) -> None:
        self.operator.append(wire.decode(sample.payload.to_bytes()))

    def status(self) -> Any:
        return self.latest.get("SupervisorStatus")

    def estimate(self) -> Any:
        return self.latest.get("StateEstimate")

    def close(self) -> None:
        self.session.close()


def save_small_png(png: bytes, path: Path, width: int = 960) -> int:
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    img = img.resize((width, round(img.height * width / img.width)), Image.Resampling.LANCZOS)
    img = img.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, optimize=True)
    return path.stat().st_size


def test_click_flies_the_emulated_blimp_switch_controller_and_estop(tmp_path: Path) -> None:
    t_begin = time.monotonic()
    bus = Bus(free_tcp_port())
    procs = Processes(tmp_path)
    udp, hport = free_udp_port(), free_tcp_port()
    zc = ["--vehicle-id", VID, "--connect", bus.endpoint, "--mode", "client"]
    try:
        def ready(proc: Any, needle: str) -> None:
            def up() -> bool:
                if proc.poll() is not None:
                    raise AssertionError(f"exited {proc.returncode}:\n{procs.log_text(proc)[-3000:]}")
                return needle in procs.log_text(proc)
            wait_for(up, STARTUP_S, needle, poll_s=0.05)

        gcs = procs.start([*blimp_command(), "gcs", "--controllers", "pid,mpc", "--controller", "pid", *zc], name="gcs")
        bridge = procs.start([*blimp_command(), "bridge", "--mavlink", f"udpin:127.0.0.1:{udp}", *zc], name="bridge")
        web = procs.start([*blimp_command(), "web", "--port", str(hport), *zc], name="web")
        for p, needle in ((bridge, "bridge ready"), (gcs, "gcs ready"), (web, "web ready")):
            ready(p, needle)
        procs.start([*blimp_command(), "emulator", "--mavlink", f"udpout:127.0.0.1:{udp}", "--vehicle-id", VID,
                     "--connect", bus.endpoint, "--mode", "client", "--seed", "2"], name="emulator")
        wait_for(lambda: (s := bus.status()) is not None and s.link_ok and s.estimator_healthy, STARTUP_S,
                 "gcs sees the link and a healthy estimate")
        t_stack = time.monotonic() - t_begin
        with browser_context(tmp_path / "profile") as (_pw, ctx):
            page = ctx.new_page()
            load_s = open_dashboard(page, f"http://127.0.0.1:{hport}")
            click_button(page, "Take control")
            wait_for(lambda: bus.status().lock_holder == "operator-0", 10, "the gcs grants the lock")
            wait_for(lambda: "you (operator-0) hold control" in panel_text(page), 10, "lock confirmed in the page")

            # click a target about 2 m to the side of the blimp, at 1.5 m altitude
            open_tab(page, "Targets")
            alt = gui_input(page, "Target altitude (m)")
            alt.fill("1.5")
            alt.press("Enter")
            click_button(page, "Top view")
            time.sleep(0.5)  # the camera glides to the new view (no event to wait for)
            box = page.locator("canvas").first.bounding_box()
            page.mouse.click(box["x"] + box["width"] / 2 - 90, box["y"] + box["height"] / 2 - 40)
            sent = wait_for(lambda: [m for m in bus.operator if isinstance(m, wire.OperatorTargets)], 10,
                            "operator/targets")[-1]
            target = sent.points_ned_m[0]
            assert target[2] == pytest.approx(-1.5)
            wait_for(lambda: tuple(bus.status().active_target_ned_m) == pytest.approx(target, abs=1e-6), 10,
                     "the gcs flies to the clicked target")
            start = bus.estimate().position_ned_m
            d0 = math.dist(start, target)
            assert d0 > 1.0, (start, target)

            # arm with confirmation
            open_tab(page, "Control")
            yes = page.get_by_role("button", name="Yes, arm", exact=True)
            click_button(page, "Arm")

            def confirm_shown() -> bool:
                with contextlib.suppress(Exception):
                    yes.last.wait_for(state="visible", timeout=10_000)
                    return True
                click_button(page, "Arm")  # again: the first click was lost on a busy machine
                return False
            wait_for(confirm_shown, 40, "the arm confirmation")
            yes.last.dispatch_event("click")  # the top dialog's button, without waiting for a still frame
            wait_for(lambda: bus.status().state == "armed", 30, "armed through gcs, bridge and vehicle")
            try:
                wait_for(lambda: math.dist(bus.estimate().position_ned_m, target) < 0.5 * d0, 60,
                         "the blimp halfway to the clicked target")
            except AssertionError as exc:
                raise AssertionError(f"{exc}; last status {bus.status()}, estimate {bus.estimate()}") from None
            open_tab(page, "Targets")
            click_button(page, "Perspective view")
            open_tab(page, "Plots")
            page.add_style_tag(content=".mantine-Notification-root { display: none !important; }")
            time.sleep(1.0)  # let the camera settle and the plots fill for the figure
            figure = FIGURE if os.environ.get("BLIMP_UPDATE_FIGURES") == "1" else tmp_path / "dashboard.png"
            size = save_small_png(page.screenshot(), figure)
            open_tab(page, "Control")
            flown = {"from": start, "to": bus.estimate().position_ned_m, "target": target}

            # controller switch through the dropdown
            page.get_by_label("Controller").click()
            page.get_by_role("option", name="mpc", exact=True).click()
            wait_for(lambda: bus.status().controller == "mpc", 15, "the gcs switched to mpc")
            wait_for(lambda: "in use: mpc" in panel_text(page), 10, "the page shows mpc in use")

            click_button(page, "E-STOP")
            wait_for(lambda: bus.status().state == "estop", 10, "supervisor in estop")
            wait_for(lambda: "ESTOP" in panel_text(page), 10, "the page shows the estop")
        print(json.dumps({"stack_up_s": round(t_stack, 1), "page_load_s": round(load_s, 2),  # noqa: T201
                          "initial_distance_m": round(d0, 2), "figure_bytes": size, "flight": flown}))
    finally:
        procs.kill_all()
        bus.close()

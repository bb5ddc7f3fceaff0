"""The viser wiring of the dashboard: scene nodes, per-browser panels, the render loop, zenoh in and out.

Thin on purpose: what to draw and what a click means live in ``web.scene``, the control lock in
``web.lock``, replay in ``web.replay``. This module only turns state into viser calls (about 30 Hz for
the scene, a few Hz for status and plots, each frame in one ``server.atomic()`` batch) and operator
actions into ``operator/targets`` and ``operator/command`` messages.

Replay is dashboard-wide (one scene per server): while it runs the banner and colours change, the
scene and plots follow the log, and nothing is published except the e-stop, which always acts on the
live vehicle (it is a safety action, not replayed data).
"""

from __future__ import annotations

import html
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from blimp import mission_file, wire
from blimp.config import ConfigError
from blimp.vehicle import THESIS_VEHICLE, VehicleDescription
from web import scene as sc
from web.lock import ControlLock, check_operator_name
from web.replay import LogReadError, ReplaySession, list_logs

if TYPE_CHECKING:  # viser itself is imported by the caller that makes the server (web.cli)
    import viser
    from viser._gui_handles import GuiModalHandle  # not re-exported by viser

log = logging.getLogger(__name__)

SUBSCRIBED = (wire.StateEstimate, wire.SupervisorStatus, wire.Reference, wire.ForceCommand, wire.VehicleStatus,
              wire.Advisory, wire.NedOrigin, wire.PreflightReport)
PLOT_WINDOWS_S = ("10", "30", "60", "120", "300")
SPEEDS = ("0.25", "0.5", "1", "2", "4", "8")

LIVE_HULL = (225, 225, 232)
STALE_HULL = (120, 120, 120)
REPLAY_HULL = (240, 170, 60)
LEVEL_COLOURS = {"ok": "#1b7f3b", "warn": "#b36b00", "bad": "#c62828"}

Publish = Callable[[Any], None]


@dataclass
class DashboardConfig:
    vehicle_id: str = "blimp1"
    geofence: sc.Box = sc.DEFAULT_GEOFENCE
    vicon_volume: sc.Box = sc.DEFAULT_VICON_VOLUME
    log_dir: Path | None = None
    mission_dir: Path | None = None
    """Where the Targets tab saves the queue as a mission file and loads one from (docs/missions.md)."""
    scene_rate_hz: float = 30.0
    panel_rate_hz: float = 4.0
    vehicle: VehicleDescription = THESIS_VEHICLE
    """The vehicle drawn (hull, gondola, propellers, markers) and whose force limit the force plot shows."""

    @property
    def force_limit_n(self) -> tuple[float, float, float]:
        """The vehicle's per-axis force limit (±), N."""
        return self.vehicle.force_limit_n


@dataclass
class PanelHandles:
    """The widgets of one browser's panel, in the order they are built (top to bottom, tab by tab).

    mypy does not see the setter of viser's ``value`` property (it is defined apart from its getter), so
    an assignment to a widget's ``value`` carries ``# type: ignore[misc]``.
    """

    banner: viser.GuiHtmlHandle
    live: viser.GuiButtonHandle
    """"Back to live", shown in replay."""
    estop: viser.GuiButtonHandle
    status: viser.GuiHtmlHandle
    # Control tab
    name: viser.GuiTextHandle
    lock_text: viser.GuiMarkdownHandle
    take: viser.GuiButtonHandle
    release: viser.GuiButtonHandle
    arm: viser.GuiButtonHandle
    disarm: viser.GuiButtonHandle
    land: viser.GuiButtonHandle
    reset: viser.GuiButtonHandle
    preflight: viser.GuiHtmlHandle
    """The preflight table (``gcs/preflight``), item by item."""
    overrides: dict[str, viser.GuiButtonHandle]
    """One "Override ITEM" button per preflight item, shown while that item fails and may be overridden."""
    controller: viser.GuiDropdownHandle[str]
    review: viser.GuiMarkdownHandle
    message: viser.GuiMarkdownHandle
    """The last thing the dashboard told this operator (also shown as a notification)."""
    # Targets tab
    altitude: viser.GuiNumberHandle[float]
    append: viser.GuiCheckboxHandle
    queue_md: viser.GuiMarkdownHandle
    index: viser.GuiNumberHandle[int]
    point: viser.GuiVector3Handle
    set_item: viser.GuiButtonHandle
    latlon: viser.GuiVector3Handle
    """Outdoors: a target as latitude, longitude (degrees) and height above home (m)."""
    go_latlon: viser.GuiButtonHandle
    up: viser.GuiButtonHandle
    delete: viser.GuiButtonHandle
    clear: viser.GuiButtonHandle
    top: viser.GuiButtonHandle
    chase: viser.GuiButtonHandle
    mission_name: viser.GuiTextHandle
    """The mission file (NAME or NAME.toml in ``DashboardConfig.mission_dir``) saved or loaded."""
    save_mission: viser.GuiButtonHandle
    load_mission: viser.GuiButtonHandle
    # Plots tab
    window: viser.GuiDropdownHandle[str]
    # Replay tab
    log_path: viser.GuiTextHandle
    log_list: viser.GuiDropdownHandle[str]
    open: viser.GuiButtonHandle
    play: viser.GuiButtonHandle
    speed: viser.GuiDropdownHandle[str]
    timeline: viser.GuiSliderHandle[float]
    replay_md: viser.GuiMarkdownHandle

    def commanding(self) -> tuple[viser.GuiButtonHandle | viser.GuiDropdownHandle[str] | viser.GuiCheckboxHandle, ...]:
        """The widgets that send commands or targets: enabled only for the control holder, live, with a link."""
        return (self.arm, self.disarm, self.land, self.reset, self.controller, self.set_item, self.up,
                self.delete, self.clear, self.append, self.go_latlon, self.load_mission, *self.overrides.values())


@dataclass
class _Panel:
    """One browser: its client, operator name, widgets and the state its refreshes compare against."""

    client: viser.ClientHandle
    name: str
    handles: PanelHandles | None = None
    """None until ``Dashboard._build_panel`` has built the widgets."""
    plots: list[viser.GuiUplotHandle] = field(default_factory=list)
    plot_window_s: float | None = None
    """The plot window the plots' x scales were last set for."""
    modal: GuiModalHandle | None = None
    """The open (or last) confirmation dialog: one at a time per browser."""
    last_status_html: str = ""
    seek_to_s: float | None = None  # a timeline position the operator typed or dragged, applied by the render loop
    last_controllers: tuple[str, ...] = ()

    @property
    def ui(self) -> PanelHandles:
        """The widgets; RuntimeError while the panel is still being built."""
        if self.handles is None:
            raise RuntimeError(f"the panel of {self.name} is not built yet")
        return self.handles


class Dashboard:
    """Builds the scene and per-client panels on a ``viser.ViserServer`` and runs the render loop."""

    def __init__(self, server: Any, config: DashboardConfig, publish: Publish | None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.server = server
        self.config = config
        self._publish = publish
        self.clock = clock
        self.lock = threading.RLock()
        self.live = sc.DashboardState()
        self.replay_state = sc.DashboardState()
        self.replay: ReplaySession | None = None
        self.control = ControlLock()
        self.panels: dict[int, _Panel] = {}
        self.inbox: deque[tuple[Any, float]] = deque(maxlen=10_000)
        self.geometry = sc.BlimpGeometry.from_vehicle(config.vehicle)
        self.draft_queue: list[sc.Vec3] = []
        self.headings: dict[sc.Vec3, float] = {}
        """Heading (rad) of each target point this dashboard sent with one (a loaded mission's), for saving."""
        self.frames = 0
        self.changed_frames = 0
        self.frame_time_s = 0.0
        """Total time spent building scene frames, s (for the status line)."""
        self._changed = False
        self.published: dict[str, int] = {}
        self.stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        self._build_scene()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        server.scene.on_click()(self._on_scene_click)

    # -------------------------------------------------------------------------- inputs

    def on_message(self, msg: Any) -> None:
        """A decoded live message (any thread)."""
        self.inbox.append((msg, self.clock()))

    def publish(self, msg: Any) -> bool:
        """Publish an operator message; refused (False) in replay except the e-stop."""
        is_estop = isinstance(msg, wire.OperatorCommand) and msg.action == "estop"
        if self._publish is None or (self.replay is not None and not is_estop):
            return False
        self._publish(msg)
        name = type(msg).__name__ + (f":{msg.action}" if hasattr(msg, "action") else "")
        self.published[name] = self.published.get(name, 0) + 1
        return True

    # -------------------------------------------------------------------------- scene

    def _build_scene(self) -> None:
        s = self.server.scene
        s.set_up_direction("+z")
        extent = 2.0 * max(10.0, *(abs(v) for v in (*self.config.geofence.min_ned_m[:2],
                                                    *self.config.geofence.max_ned_m[:2]))) + 4.0
        s.add_grid("/ground", width=extent, height=extent, cell_size=1.0, section_size=5.0, plane="xy")
        s.add_line_segments("/geofence", self.config.geofence.edges_viser(), colors=(0.85, 0.2, 0.2), thickness=0.03)
        s.add_line_segments("/vicon_volume", self.config.vicon_volume.edges_viser(), colors=(0.3, 0.6, 0.3),
                            thickness=0.015)
        s.add_label("/geofence/label", "geofence", position=tuple(sc.ned_to_viser(self.config.geofence.max_ned_m)))
        s.add_frame("/axes", axes_length=0.6, axes_radius=0.02)
        s.add_label("/axes/north", "N", position=(0.8, 0.0, 0.0))
        g = self.geometry
        a, b = g.hull_semi_axes_m
        mesh = sc.ellipsoid_mesh(a, b)
        self.blimp = s.add_frame("/blimp", show_axes=False)
        self.hull = s.add_mesh_simple("/blimp/hull", mesh.vertices, mesh.faces, color=LIVE_HULL, opacity=0.9)
        self.gondola = s.add_box("/blimp/gondola", dimensions=g.gondola_size_m, color=(60, 60, 70),
                                 position=g.gondola_flu_m)
        # propeller discs: the cylinder axis is its local z; main disc faces forward, tail disc sideways
        s.add_cylinder("/blimp/main_prop", radius=0.12, height=0.02, color=(30, 30, 30), position=g.main_prop_flu_m,
                       wxyz=(math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0))
        s.add_cylinder("/blimp/tail_prop", radius=0.1, height=0.02, color=(30, 30, 30), position=g.tail_prop_flu_m,
                       wxyz=(math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0))
        for i, m in enumerate(g.markers_flu_m):
            s.add_icosphere(f"/blimp/marker_{i}", radius=0.03, color=(250, 250, 250), position=m)
        s.add_box("/blimp/fin", dimensions=(0.35, 0.02, 0.4), color=(90, 90, 110), position=(-a + 0.2, 0.0, 0.3))
        self.stale_label = s.add_label("/blimp/stale", "", position=(0.0, 0.0, b + 0.5), visible=False)
        self.trail = s.add_line_segments("/trail", np.zeros((1, 2, 3)), colors=(0.1, 0.45, 0.9), thickness=0.03,
                                         visible=False)
        self.target = s.add_icosphere("/target", radius=0.15, color=(230, 40, 40), visible=False)
        self.queue = s.add_point_cloud("/queue", points=np.zeros((1, 3)), colors=(255, 140, 0), point_size=0.2,
                                       visible=False)
        self.queue_path = s.add_line_segments("/queue_path", np.zeros((1, 2, 3)), colors=(1.0, 0.55, 0.0),
                                              thickness=0.015, visible=False)
        self.reference = s.add_icosphere("/reference", radius=0.08, color=(40, 160, 40), visible=False)
        self.predicted = s.add_line_segments("/predicted", np.zeros((1, 2, 3)), colors=(0.6, 0.2, 0.8), thickness=0.03,
                                             visible=False)
        self.forces = s.add_arrows("/forces", np.zeros((1, 2, 3)), colors=(220, 30, 30), shaft_radius=0.025,
                                   head_radius=0.06, head_length=0.12, visible=False)
        # outdoors: home (the NED origin) with its coordinates, once the station publishes it (gcs/home)
        self.home = s.add_icosphere("/home", radius=0.25, color=(40, 90, 220), visible=False)
        self.home_label = s.add_label("/home/label", "home", position=(0.0, 0.0, 0.6), visible=False)
        self.wind = s.add_arrows("/wind", np.zeros((1, 2, 3)), colors=(30, 120, 220), shaft_radius=0.03,
                                 head_radius=0.08, head_length=0.15, visible=False)
        self._last: dict[str, Any] = {}

    def _set(self, key: str, value: Any, apply: Callable[[Any], None]) -> None:
        """Send a property only when it changed (keeps the websocket quiet when nothing moves)."""
        old = self._last.get(key, None)
        same = (old is not None and isinstance(value, np.ndarray) and isinstance(old, np.ndarray)
                and old.shape == value.shape and np.array_equal(old, value)) or (
            not isinstance(value, np.ndarray) and old == value and key in self._last)
        if not same:
            self._last[key] = value
            self._changed = True
            apply(value)

    def shown_state(self) -> tuple[sc.DashboardState, float]:
        """The state to draw and its 'now' (log time in replay)."""
        if self.replay is not None:
            return self.replay_state, self.replay.time_s(self.clock())
        return self.live, self.clock()

    def render_scene(self) -> None:
        """One scene frame (called by the render loop; safe to call from tests)."""
        t0 = time.perf_counter()
        with self.lock:
            while self.inbox:
                msg, at = self.inbox.popleft()
                self.live.on_message(msg, at)
                if isinstance(msg, wire.SupervisorStatus):
                    self.control.on_gcs_holder(msg.lock_holder)
                    self.draft_queue = [p for p in (msg.active_target_ned_m, *msg.queue_ned_m)
                                        if all(math.isfinite(v) for v in p)]
            if self.replay is not None:
                self.replay.step(self.replay_state, self.clock())
            state, now = self.shown_state()
            self._changed = False
            with self.server.atomic():
                self._draw(state, now)
            self.frames += 1
            self.changed_frames += self._changed
            self.frame_time_s += time.perf_counter() - t0

    def _draw(self, state: sc.DashboardState, now: float) -> None:
        est = state.get(wire.StateEstimate)
        stale = state.estimate_stale(now)
        replay = self.replay is not None
        if isinstance(est, wire.StateEstimate):
            pos = tuple(float(v) for v in sc.ned_to_viser(est.position_ned_m))
            self._set("pos", pos, lambda v: setattr(self.blimp, "position", v))
            self._set("wxyz", sc.wxyz_viser_from_rpy(*est.attitude_rpy_rad), lambda v: setattr(self.blimp, "wxyz", v))
            wind = sc.wind_arrow_viser(est)
            self._set("wind_vis", wind is not None, lambda v: setattr(self.wind, "visible", v))
            if wind is not None:
                self._set("wind", wind, lambda v: setattr(self.wind, "points", v.astype(np.float32)))
        link_down, link_age = sc.link_down(state, now)
        colour = REPLAY_HULL if replay else (STALE_HULL if stale or link_down else LIVE_HULL)
        self._set("hull_colour", colour, lambda v: setattr(self.hull, "color", v))
        age = state.age_s(wire.StateEstimate, now)
        label = f"STALE {sc.fmt_age(age)}" if stale else ""
        if link_down:
            label = (label + ", " if label else "") + f"LINK DOWN {sc.fmt_age(link_age)}"
        self._set("stale_vis", bool(label), lambda v: setattr(self.stale_label, "visible", v))
        if label:
            self._set("stale_text", label, lambda v: setattr(self.stale_label, "text", v))
        segs, cols = state.trail.segments(now)
        self._set("trail_vis", len(segs) > 0, lambda v: setattr(self.trail, "visible", v))
        if len(segs):
            self._set("trail", segs, lambda v: self._set_segments(self.trail, v, cols))
        ss = state.get(wire.SupervisorStatus)
        tgt = ss.active_target_ned_m if isinstance(ss, wire.SupervisorStatus) else (math.nan,) * 3
        has_tgt = all(math.isfinite(v) for v in tgt)
        self._set("tgt_vis", has_tgt, lambda v: setattr(self.target, "visible", v))
        if has_tgt:
            self._set("tgt", tuple(sc.ned_to_viser(tgt)), lambda v: setattr(self.target, "position", v))
        queue = [p for p in (ss.queue_ned_m if isinstance(ss, wire.SupervisorStatus) else ())
                 if all(math.isfinite(v) for v in p)]
        self._set("queue_vis", bool(queue), lambda v: setattr(self.queue, "visible", v))
        self._set("queue_path_vis", bool(queue) and has_tgt, lambda v: setattr(self.queue_path, "visible", v))
        if queue:
            self._set("queue", sc.ned_to_viser(np.array(queue)), lambda v: setattr(
                self.queue, "points", v.astype(np.float32)))
            if has_tgt:
                self._set("queue_path", sc.polyline_segments([tgt, *queue]), lambda v: setattr(
                    self.queue_path, "points", v.astype(np.float32)))
        ref = state.get(wire.Reference)
        ref_ok = isinstance(ref, wire.Reference) and all(
            math.isfinite(v) for v in (ref.north_m, ref.east_m, ref.altitude_m))
        self._set("ref_vis", ref_ok, lambda v: setattr(self.reference, "visible", v))
        if isinstance(ref, wire.Reference) and ref_ok:
            self._set("ref", tuple(sc.ned_to_viser((ref.north_m, ref.east_m, -ref.altitude_m))),
                      lambda v: setattr(self.reference, "position", v))
        pred = (sc.polyline_segments(ss.predicted_ned_m) if isinstance(ss, wire.SupervisorStatus)
                else np.zeros((0, 2, 3)))
        self._set("pred_vis", len(pred) > 0, lambda v: setattr(self.predicted, "visible", v))
        if len(pred):
            self._set("pred", pred, lambda v: setattr(self.predicted, "points", v.astype(np.float32)))
        home = state.get(wire.NedOrigin)
        self._set("home_vis", isinstance(home, wire.NedOrigin), self._show_home)
        if isinstance(home, wire.NedOrigin):
            self._set("home_text", sc.home_label(home), lambda v: setattr(self.home_label, "text", v))
        cmd = state.get(wire.ForceCommand)
        arrows = np.zeros((0, 2, 3))
        if isinstance(est, wire.StateEstimate) and isinstance(cmd, wire.ForceCommand) and not stale and (
                state.age_s(wire.ForceCommand, now) < 1.0):
            arrows = sc.force_arrows_viser(est, cmd, self.geometry)
        self._set("forces_vis", len(arrows) > 0, lambda v: setattr(self.forces, "visible", v))
        if len(arrows):
            self._set("forces", arrows, lambda v: self._set_arrows(v))

    def _show_home(self, visible: bool) -> None:
        self.home.visible = visible
        self.home_label.visible = visible

    def _set_segments(self, handle: Any, segs: np.ndarray, cols: np.ndarray) -> None:
        handle.points = segs.astype(np.float32)
        handle.colors = (np.clip(cols, 0, 1) * 255).astype(np.uint8)

    def _set_arrows(self, arrows: np.ndarray) -> None:
        self.forces.points = arrows.astype(np.float32)
        self.forces.colors = np.tile(np.array([[220, 30, 30]], dtype=np.uint8), (len(arrows), 1))

    # -------------------------------------------------------------------------- panels

    def _on_connect(self, client: viser.ClientHandle) -> None:
        panel = _Panel(client, f"operator-{client.client_id}")
        with client.atomic():
            client.camera.up_direction = (0.0, 0.0, 1.0)
            client.camera.position = (-9.0, -7.0, 7.0)
            client.camera.look_at = (0.0, 0.0, 1.0)
        with self.lock:
            self.panels[client.client_id] = panel
        try:
            self._build_panel(panel)
        except Exception:  # a browser that left while its panel was built
            log.exception("building the panel of client %s", client.client_id)
        log.info("browser %d connected (%d watching)", client.client_id, len(self.panels))

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self.lock:
            self.panels.pop(client.client_id, None)
            if self.control.release(client.client_id):
                log.info("browser %d left holding control: lock released locally", client.client_id)

    def _build_panel(self, p: _Panel) -> None:
        gui = p.client.gui
        banner = gui.add_html(self._banner_html(), order=0)
        live = gui.add_button("Back to live", color="green", order=0.5, visible=self.replay is not None)
        live.on_click(lambda e: self.close_replay())
        estop = gui.add_button("E-STOP", color="red", icon=None, order=1, hint="zero force and disarm at once")
        estop.on_click(lambda e: self._estop(p))
        status = gui.add_html("", order=2)
        tabs = gui.add_tab_group(order=3)
        with tabs.add_tab("Control"):
            name = gui.add_text("Operator", initial_value=p.name)
            lock_text = gui.add_markdown("control is free")
            take = gui.add_button("Take control")
            release = gui.add_button("Release control")
            take.on_click(lambda e: self._take(p))
            release.on_click(lambda e: self._release(p))
            name.on_update(lambda e: self._rename(p))
            arm = gui.add_button("Arm", color="orange")
            disarm = gui.add_button("Disarm")
            arm.on_click(lambda e: self._confirm(p, "arm"))
            disarm.on_click(lambda e: self._confirm(p, "disarm"))
            land = gui.add_button("Land")

            def on_land(_: Any) -> None:
                self._command(p, "land")

            land.on_click(on_land)
            reset = gui.add_button("Reset e-stop")
            reset.on_click(lambda e: self._confirm(p, "reset_estop"))
            preflight = gui.add_html(sc.preflight_html(None, math.inf))
            overrides = {}
            for item in map(str, wire.PreflightCheck):
                b = gui.add_button(f"Override {item}", color="yellow", visible=False,
                                   hint=f"arm despite the failed preflight item {item} (logged)")

                def on_override(_: Any, item: str = item) -> None:
                    self._confirm_override(p, item)

                b.on_click(on_override)
                overrides[item] = b
            controller = gui.add_dropdown("Controller", ("(none)",), initial_value="(none)")
            controller.on_update(lambda e: self._select_controller(p))
            review = gui.add_markdown("review: (no ground station)")
            message = gui.add_markdown("")
        with tabs.add_tab("Targets"):
            altitude = gui.add_number("Target altitude (m)", initial_value=1.5, min=0.0, max=20.0, step=0.1)
            append = gui.add_checkbox("Click appends to queue", initial_value=False)
            queue_md = gui.add_markdown("queue: empty")
            index = gui.add_number("Queue item #", initial_value=1, min=1, max=100, step=1)
            point = gui.add_vector3("Item N, E, alt (m)", initial_value=(0.0, 0.0, 1.5), step=0.1)
            set_item = gui.add_button("Set item")
            up = gui.add_button("Move up")
            delete = gui.add_button("Delete item")
            clear = gui.add_button("Clear queue")
            set_item.on_click(lambda e: self._edit_queue(p, "set"))
            up.on_click(lambda e: self._edit_queue(p, "up"))
            delete.on_click(lambda e: self._edit_queue(p, "delete"))
            clear.on_click(lambda e: self._edit_queue(p, "clear"))
            latlon = gui.add_vector3("Target lat, lon (deg), alt (m)", initial_value=(0.0, 0.0, 1.5), step=1e-6,
                                     hint="outdoors: latitude and longitude (WGS-84), height above home")
            go_latlon = gui.add_button("Go to lat/lon")
            go_latlon.on_click(lambda e: self._latlon_target(p))
            top = gui.add_button("Top view")
            top.on_click(lambda e: self.top_view(p.client))
            chase = gui.add_button("Perspective view")
            chase.on_click(lambda e: self.perspective_view(p.client))
            where = str(self.config.mission_dir) if self.config.mission_dir else "no --mission-dir"
            mission_name = gui.add_text("Mission file", initial_value="queue", hint=f"NAME in {where}")
            save_mission = gui.add_button("Save queue as mission", disabled=self.config.mission_dir is None)
            load_mission = gui.add_button("Load mission", disabled=self.config.mission_dir is None)
            save_mission.on_click(lambda e: self._save_mission(p))
            load_mission.on_click(lambda e: self._load_mission(p))
        with tabs.add_tab("Plots"):
            window = gui.add_dropdown("Window (s)", PLOT_WINDOWS_S, initial_value="30")
            self._build_plots(p)
        with tabs.add_tab("Replay"):
            logs = [str(f) for f in list_logs(self.config.log_dir)] if self.config.log_dir else []
            log_path = gui.add_text("Log file", initial_value=logs[0] if logs else "")
            log_list = gui.add_dropdown("Recent logs", tuple(logs) or ("(none)",))
            log_list.on_update(lambda e: setattr(log_path, "value", log_list.value)
                               if log_list.value != "(none)" else None)
            open_ = gui.add_button("Open replay")
            open_.on_click(lambda e: self._open_replay(p))
            play = gui.add_button("Play / pause")
            play.on_click(lambda e: self._play_pause())
            speed = gui.add_dropdown("Speed", SPEEDS, initial_value="1")
            speed.on_update(lambda e: self._replay_speed(float(speed.value)))
            timeline = gui.add_slider("Time (s)", min=0.0, max=1.0, step=0.1, initial_value=0.0)

            async def on_timeline(event: Any) -> None:  # async: viser awaits it on its loop as the value arrives
                self._on_timeline(p, event)

            timeline.on_update(on_timeline)
            replay_md = gui.add_markdown("")
        p.handles = PanelHandles(
            banner=banner, live=live, estop=estop, status=status,
            name=name, lock_text=lock_text, take=take, release=release, arm=arm, disarm=disarm, land=land,
            reset=reset, preflight=preflight, overrides=overrides, controller=controller, review=review,
            message=message,
            altitude=altitude, append=append, queue_md=queue_md, index=index, point=point, set_item=set_item,
            up=up, delete=delete, clear=clear, latlon=latlon, go_latlon=go_latlon, top=top, chase=chase,
            mission_name=mission_name, save_mission=save_mission, load_mission=load_mission,
            window=window,
            log_path=log_path, log_list=log_list, open=open_, play=play, speed=speed, timeline=timeline,
            replay_md=replay_md)
        self.update_panel(p)

    def _build_plots(self, p: _Panel) -> None:
        import viser.uplot as up

        z = (np.zeros(1), np.zeros(1), np.zeros(1))
        for axis in ("north", "east", "altitude"):
            p.plots.append(p.client.gui.add_uplot(
                data=z, series=(up.Series(label="t (s)"), up.Series(label=f"{axis} est", stroke="#1f77b4", width=2),
                                up.Series(label=f"{axis} ref", stroke="#2ca02c", width=1, dash=(6.0, 4.0))),
                title=f"{axis} (m)", height=150, scales=self._scales(30.0)))
        lim = self.config.force_limit_n
        p.plots.append(p.client.gui.add_uplot(
            data=(np.zeros(1),) * 6,
            series=(up.Series(label="t (s)"), up.Series(label="Fx", stroke="#d62728", width=2),
                    up.Series(label="Fy", stroke="#9467bd", width=2), up.Series(label="Fz", stroke="#8c564b", width=2),
                    up.Series(label=f"+{lim[0]:g} N", stroke="#999", dash=(3.0, 3.0)),
                    up.Series(label=f"-{lim[0]:g} N", stroke="#999", dash=(3.0, 3.0))),
            title="commanded force, body FRD (N)", height=170, scales=self._scales(30.0)))

    @staticmethod
    def _scales(window_s: float) -> Any:
        """A fixed x range (seconds before now): uPlot's own x auto-range does not follow later data."""
        return {"x": {"time": False, "auto": False, "range": (-window_s, 0.0)}}

    def _banner_html(self, advisory: object = None) -> str:
        """Live or replay, and below it the station's advisory (``gcs.envelope``) while one is raised."""
        if self.replay is not None:
            top = ('<div id="blimp-banner" style="background:#e65100;color:white;padding:8px;font-weight:bold;'
                   f'text-align:center">REPLAY: {html.escape(self.replay.path.name)}, commands disabled</div>')
        else:
            top = ('<div id="blimp-banner" style="background:#1b5e20;color:white;padding:6px;text-align:center">'
                   f'LIVE: {html.escape(self.config.vehicle_id)}</div>')
        if isinstance(advisory, wire.Advisory) and advisory.active:
            top += ('<div id="blimp-advisory" style="background:#f9a825;color:black;padding:6px;font-weight:bold;'
                    f'text-align:center">&#9888; {html.escape(advisory.text)}</div>')
        return top

    def update_panel(self, p: _Panel) -> None:
        """Refresh one browser's status, lock and controller widgets (a few Hz); nothing while it is being built."""
        h = p.handles
        if h is None:
            return
        with self.lock:
            state, now = self.shown_state()
            rows = sc.status_lines(state, now, replay=self.replay is not None)
            lock_text = self.control.describe(p.client.client_id)
            holds = self.control.holds(p.client.client_id)
            ss = state.get(wire.SupervisorStatus)
            advisory = state.get(wire.Advisory)
            pf = state.get(wire.PreflightReport)
            pf_age = state.age_s(wire.PreflightReport, now)
            queue = list(self.draft_queue)
        cells = "".join(
            f'<tr><td style="padding:1px 6px;color:#555">{html.escape(k)}</td>'
            f'<td style="padding:1px 6px;color:{LEVEL_COLOURS[lvl]};font-weight:600">{html.escape(v)}</td></tr>'
            for k, v, lvl in rows)
        status = ('<div style="height:14em;overflow-y:auto">'
                  f'<table id="blimp-status" style="font-size:0.8em;width:100%">{cells}</table></div>')
        if status != p.last_status_html:
            h.status.content = status
            p.last_status_html = status
        replay = self.replay is not None
        md = f"**{lock_text}**"
        if h.lock_text.content != md:
            h.lock_text.content = md
        can = holds and not replay and self._publish is not None
        for widget in h.commanding():
            if widget.disabled != (not can):
                widget.disabled = not can
        if h.take.disabled != (holds or replay):
            h.take.disabled = holds or replay
        if h.release.disabled != (not holds):
            h.release.disabled = not holds
        if h.name.disabled != holds:
            h.name.disabled = holds
        if isinstance(ss, wire.SupervisorStatus) and ss.controllers and ss.controllers != p.last_controllers:
            p.last_controllers = ss.controllers
            h.controller.options = ss.controllers
            if ss.controller in ss.controllers:
                h.controller.value = ss.controller  # type: ignore[misc]  # see PanelHandles
        if isinstance(ss, wire.SupervisorStatus) and ss.controllers:
            reviews = ", ".join(f"{c}: {r}" for c, r in zip(ss.controllers, ss.review, strict=False))
            txt = f"in use: **{ss.controller}**; review: {reviews}"
            if h.review.content != txt:
                h.review.content = txt
        report = pf if isinstance(pf, wire.PreflightReport) else None
        pf_html = sc.preflight_html(report, pf_age)
        if h.preflight.content != pf_html:
            h.preflight.content = pf_html
        offer = sc.preflight_overridable(report) if not replay else ()
        for item, button in h.overrides.items():
            if button.visible != (item in offer):
                button.visible = item in offer
        qtxt = "queue: empty" if not queue else "queue (1 = active):  \n" + "  \n".join(
            f"{i + 1}. N {q[0]:+.2f} E {q[1]:+.2f} alt {-q[2]:.2f}" for i, q in enumerate(queue))
        if h.queue_md.content != qtxt:
            h.queue_md.content = qtxt
        banner = self._banner_html(advisory)
        if h.banner.content != banner:
            h.banner.content = banner
        if h.live.visible != replay:
            h.live.visible = replay
        if self.replay is not None:
            r = self.replay
            off = r.offset_s(self.clock())
            rtxt = (f"**{html.escape(r.path.name)}**: {off:.1f} / {r.duration_s:.1f} s, "
                    f"{'paused' if r.paused else 'playing'}, {len(r.items)} messages")
            if h.replay_md.content != rtxt:
                h.replay_md.content = rtxt
            if h.timeline.max != max(r.duration_s, 0.1):
                h.timeline.max = max(r.duration_s, 0.1)
            if p.seek_to_s is None:  # never write over a seek the render loop has not applied yet
                h.timeline.value = round(min(off, r.duration_s), 1)  # type: ignore[misc]  # see PanelHandles
        elif h.replay_md.content:
            h.replay_md.content = ""

    def update_plots(self, p: _Panel) -> None:
        """Redraw one browser's plots over its chosen window; nothing while it is being built."""
        h = p.handles
        if h is None:
            return
        with self.lock:
            state, now = self.shown_state()
            window = float(h.window.value)
            pos = state.position.window(now, window)
            frc = state.force.window(now, window)
        if p.plot_window_s != window:
            p.plot_window_s = window
            for plot in p.plots:
                plot.scales = self._scales(window)
        if len(pos[0]) >= 2:
            for i, plot in enumerate(p.plots[:3]):
                est = sc.fill_gaps(pos[1 + i], np.zeros_like(pos[0]))
                plot.data = (pos[0], est, sc.fill_gaps(pos[4 + i], est))
        if len(frc[0]) >= 2:
            lim = self.config.force_limit_n[0]
            ones = np.ones_like(frc[0])
            zero = np.zeros_like(frc[0])
            p.plots[3].data = (frc[0], *(sc.fill_gaps(f, zero) for f in frc[1:4]), ones * lim, -ones * lim)

    # -------------------------------------------------------------------------- actions

    def _say(self, p: _Panel, text: str) -> None:
        if p.handles is not None:  # None: a callback while the panel is still being built
            p.handles.message.content = text
        if text:
            p.client.add_notification(title="dashboard", body=text, auto_close_seconds=4.0)

    def _operator(self, p: _Panel) -> str:
        return p.name

    def _estop(self, p: _Panel) -> None:
        ok = self.publish(wire.OperatorCommand(time.time_ns(), self._operator(p), "estop", ""))
        log.warning("E-STOP from %s (%s)", p.name, "sent" if ok else "NOT SENT: no zenoh session")
        self._say(p, "E-STOP sent" if ok else "E-STOP could not be sent (no ground-station link)")

    def _may_command(self, p: _Panel) -> bool:
        if self.replay is not None:
            self._say(p, "replay mode: commands are disabled")
            return False
        if not self.control.holds(p.client.client_id):
            self._say(p, f"take control first ({self.control.describe(p.client.client_id)})")
            return False
        return True

    def _command(self, p: _Panel, action: str, argument: str = "") -> bool:
        with self.lock:
            if not self._may_command(p):
                return False
        ok = self.publish(wire.OperatorCommand(time.time_ns(), self._operator(p), action, argument))
        if ok:
            log.info("%s: %s %s", p.name, action, argument)
        return ok

    def _confirm(self, p: _Panel, action: str) -> None:
        with self.lock:
            if not self._may_command(p):
                return
        words = {"arm": "Arm the vehicle? The controller starts commanding force.",
                 "disarm": "Disarm? The motors stop at once.",
                 "reset_estop": "Reset the e-stop? The vehicle stays disarmed until armed."}
        previous, p.modal = p.modal, None
        if previous is not None and not previous.closed:
            previous.close()  # one confirmation at a time per browser
        with p.client.gui.add_modal(f"Confirm {action}") as modal:
            p.modal = modal
            p.client.gui.add_markdown(words.get(action, action))
            yes = p.client.gui.add_button(f"Yes, {action}", color="red" if action == "arm" else None)
            no = p.client.gui.add_button("Cancel")

            def do(_: Any) -> None:
                modal.close()
                if self._command(p, action):
                    self._say(p, f"{action} sent")

            yes.on_click(do)
            no.on_click(lambda _: modal.close())

    def _confirm_override(self, p: _Panel, item: str) -> None:
        """Ask, then send ``override ITEM``: the next arm goes ahead despite that failed preflight item."""
        with self.lock:
            if not self._may_command(p):
                return
            pf = self.live.get(wire.PreflightReport)
        why = ""
        if isinstance(pf, wire.PreflightReport) and item in pf.names:
            i = pf.names.index(item)
            why = f" ({pf.reasons[i]}; measured {pf.measured[i]}, limit {pf.limits[i]})"
        previous, p.modal = p.modal, None
        if previous is not None and not previous.closed:
            previous.close()
        with p.client.gui.add_modal(f"Override {item}") as modal:
            p.modal = modal
            p.client.gui.add_markdown(f"The preflight item **{item}** fails{html.escape(why)}. Override it for the "
                                      "next arm? The override is logged under your name.")
            yes = p.client.gui.add_button(f"Yes, override {item}", color="red")
            no = p.client.gui.add_button("Cancel")

            def do(_: Any) -> None:
                modal.close()
                if self._command(p, "override", item):
                    self._say(p, f"override of {item} sent")

            yes.on_click(do)
            no.on_click(lambda _: modal.close())

    def _take(self, p: _Panel) -> None:
        with self.lock:
            try:
                why = self.control.take(p.client.client_id, p.name)
            except ValueError as exc:
                why = str(exc)
        if why:
            self._say(p, why)
            return
        self.publish(wire.OperatorCommand(time.time_ns(), p.name, "take_lock", ""))
        self._say(p, f"{p.name} holds control")
        self._refresh_all_panels()

    def _release(self, p: _Panel) -> None:
        with self.lock:
            released = self.control.release(p.client.client_id)
        if released:
            self.publish(wire.OperatorCommand(time.time_ns(), p.name, "release_lock", ""))
            self._say(p, "control released")
        self._refresh_all_panels()

    def _rename(self, p: _Panel) -> None:
        try:
            name = check_operator_name(p.ui.name.value)
        except ValueError as exc:
            self._say(p, str(exc))
            return
        with self.lock:
            taken = any(o.name == name for cid, o in self.panels.items() if cid != p.client.client_id)
        if taken:
            self._say(p, f"operator name {name!r} is used by another browser")
            return
        p.name = name

    def _select_controller(self, p: _Panel) -> None:
        value = p.ui.controller.value
        with self.lock:
            ss = self.live.get(wire.SupervisorStatus)
        if value == "(none)" or (isinstance(ss, wire.SupervisorStatus) and value == ss.controller):
            return
        if self._command(p, "select_controller", value):
            self._say(p, f"controller {value} requested")

    def _on_scene_click(self, event: Any) -> None:
        p = self.panels.get(event.client_id)
        if p is None or p.handles is None:
            return
        log.info("click from %s: ray origin %s direction %s", p.name, np.round(event.ray_origin, 3),
                 np.round(event.ray_direction, 3))
        try:
            alt = float(p.handles.altitude.value)
            point = sc.ground_click_to_ned(event.ray_origin, event.ray_direction, alt)
        except ValueError as exc:
            self._say(p, f"click ignored: {exc}")
            return
        if point is None:
            self._say(p, "click ignored: the ray does not reach the ground")
            return
        if not self.config.geofence.contains(point):
            self._say(p, f"target N {point[0]:.2f} E {point[1]:.2f} alt {alt:.2f} is outside the geofence")
            return
        with self.lock:
            if not self._may_command(p):
                return
            append = bool(p.handles.append.value)
            if append:
                self.draft_queue.append(point)
            else:
                self.draft_queue = [point]
        msg = wire.OperatorTargets(time.time_ns(), p.name, "append" if append else "replace", (point,), (math.nan,))
        if self.publish(msg):
            self._say(p, f"target N {point[0]:+.2f} E {point[1]:+.2f} alt {alt:.2f} m "
                         f"({'appended' if append else 'replaces the queue'})")

    def _latlon_target(self, p: _Panel) -> None:
        """A target typed as latitude, longitude and height above home, converted with the station's home."""
        lat, lon, alt = (float(v) for v in p.ui.latlon.value)
        with self.lock:
            home = self.live.get(wire.NedOrigin)
        try:
            point = sc.latlon_to_ned(lat, lon, alt, home if isinstance(home, wire.NedOrigin) else None)
        except ValueError as exc:
            self._say(p, f"target refused: {exc}")
            return
        if not self.config.geofence.contains(point):
            self._say(p, f"target lat {lat:.7f} lon {lon:.7f} (N {point[0]:.1f} E {point[1]:.1f}) is outside the "
                         "geofence")
            return
        with self.lock:
            if not self._may_command(p):
                return
            append = bool(p.ui.append.value)
            self.draft_queue = [*self.draft_queue, point] if append else [point]
        msg = wire.OperatorTargets(time.time_ns(), p.name, "append" if append else "replace", (point,), (math.nan,))
        if self.publish(msg):
            self._say(p, f"target lat {lat:.7f} lon {lon:.7f} alt {alt:.2f} m: N {point[0]:+.2f} E {point[1]:+.2f}")

    def _edit_queue(self, p: _Panel, what: str) -> None:
        with self.lock:
            if not self._may_command(p):
                return
            q = list(self.draft_queue)
            i = int(p.ui.index.value) - 1
            if what == "clear":
                q = []
            elif not 0 <= i < len(q) and not (what == "set" and i == len(q)):
                self._say(p, f"queue has no item #{i + 1}")
                return
            elif what == "set":
                n, e, alt = (float(v) for v in p.ui.point.value)
                pt = (n, e, -alt)
                if not self.config.geofence.contains(pt):
                    self._say(p, "point is outside the geofence")
                    return
                q[i:i + 1] = [pt]
            elif what == "up":
                if i == 0:
                    return
                q[i - 1], q[i] = q[i], q[i - 1]
            elif what == "delete":
                del q[i]
            self.draft_queue = q
        if q:
            msg = wire.OperatorTargets(time.time_ns(), p.name, "replace", tuple(q), (math.nan,) * len(q))
        else:
            msg = wire.OperatorTargets(time.time_ns(), p.name, "clear", (), ())
        if self.publish(msg):
            self._say(p, f"queue: {len(q)} targets")

    def mission_path(self, name: str) -> Path:
        """``mission_dir/NAME.toml``; ValueError without a mission folder or for a name that is no plain file name."""
        if self.config.mission_dir is None:
            raise ValueError("no mission folder: start the dashboard with --mission-dir DIR")
        return self.config.mission_dir / mission_file.check_file_name(name.strip())

    def save_queue(self, name: str, operator: str = "") -> Path:
        """Write the target queue (active target first) as a mission of goto steps; returns the file."""
        path = self.mission_path(name)
        with self.lock:
            queue = list(self.draft_queue)
            yaws = [self.headings.get(q, math.nan) for q in queue]
        if not queue:
            raise ValueError("the queue is empty: nothing to save")
        mission = mission_file.queue_mission(path.stem, queue, yaws, description=f"target queue saved from the "
                                             f"dashboard{' by ' + operator if operator else ''}")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".toml.part")
        tmp.write_text(mission_file.dumps(mission))
        tmp.replace(path)
        return path

    def mission_targets(self, name: str) -> tuple[wire.OperatorTargets, str]:
        """The targets of a mission file (checked against the geofence drawn) as the queue to send, and what
        the dashboard leaves out (its controller, land and wait steps: the queue carries targets only)."""
        path = self.mission_path(name)
        mission = mission_file.load_mission(path, fence=self.config.geofence)  # ConfigError: one line
        targets = mission.targets()
        if not targets:
            raise ValueError(f"mission file {path} has no targets (goto or queue steps)")
        skipped = sorted({s.kind for s in mission.steps if s.kind not in ("goto", "queue", "arrive")})
        msg = wire.OperatorTargets(time.time_ns(), "", "replace", tuple(t.ned_m for t in targets),
                                   tuple(t.yaw_rad for t in targets))
        return msg, ", ".join(skipped)

    def _save_mission(self, p: _Panel) -> None:
        try:
            path = self.save_queue(str(p.ui.mission_name.value), p.name)
        except (ValueError, OSError) as exc:
            self._say(p, f"not saved: {exc}")
            return
        log.info("%s saved the queue as %s", p.name, path)
        self._say(p, f"queue saved as {path}")

    def _load_mission(self, p: _Panel) -> None:
        with self.lock:
            if not self._may_command(p):
                return
        try:
            msg, skipped = self.mission_targets(str(p.ui.mission_name.value))
        except (ValueError, OSError) as exc:  # ConfigError is a ValueError
            self._say(p, f"not loaded: {exc}" if not isinstance(exc, ConfigError) else str(exc))
            return
        msg = wire.OperatorTargets(msg.stamp_ns, p.name, msg.action, msg.points_ned_m, msg.yaw_rad)
        with self.lock:
            self.draft_queue = list(msg.points_ned_m)
            self.headings = {q: y for q, y in zip(msg.points_ned_m, msg.yaw_rad, strict=True) if math.isfinite(y)}
        if self.publish(msg):
            self._say(p, f"queue: {len(msg.points_ned_m)} targets from {p.ui.mission_name.value}"
                         + (f" (left out: {skipped} steps; the queue carries targets only)" if skipped else ""))

    def top_view(self, client: viser.ClientHandle, height_m: float = 22.0) -> None:
        """Look straight down on the blimp (or the origin) from ``height_m``."""
        with self.lock:
            est = self.shown_state()[0].get(wire.StateEstimate)
        c = sc.ned_to_viser(est.position_ned_m if isinstance(est, wire.StateEstimate) else (0.0, 0.0, 0.0))
        with client.atomic():
            client.camera.position = (float(c[0]) - 0.05 * height_m, float(c[1]), height_m)
            client.camera.look_at = (float(c[0]), float(c[1]), 0.0)

    def perspective_view(self, client: viser.ClientHandle, distance_m: float = 9.0) -> None:
        """Look at the blimp from the south-west, above (north up-right on screen)."""
        with self.lock:
            est = self.shown_state()[0].get(wire.StateEstimate)
        c = sc.ned_to_viser(est.position_ned_m if isinstance(est, wire.StateEstimate) else (0.0, 0.0, -1.0))
        eye = c + np.array([-0.7, 0.55, 0.45]) * distance_m
        with client.atomic():
            client.camera.position = (float(eye[0]), float(eye[1]), float(eye[2]))
            client.camera.look_at = (float(c[0]), float(c[1]), float(c[2]))

    # -------------------------------------------------------------------------- replay

    def open_replay(self, path: str | Path, speed: float = 1.0, play: bool = True) -> ReplaySession:
        session = ReplaySession(path, self.config.vehicle_id, self.clock(), speed)
        with self.lock:
            self.replay = session
            self.replay_state = sc.DashboardState()
            session.seek(self.replay_state, 0.0, self.clock())
            if play:
                session.play(self.clock())
        self.server.gui.configure_theme(brand_color=(230, 81, 0))
        log.info("replay of %s: %d messages, %.1f s", path, len(session.items), session.duration_s)
        self._refresh_all_panels()
        return session

    def close_replay(self) -> None:
        with self.lock:
            self.replay = None
        self.server.gui.configure_theme(brand_color=None)
        self._refresh_all_panels()

    def _open_replay(self, p: _Panel) -> None:
        with self.lock:
            holder = self.control.holder_client
        if holder is not None and holder != p.client.client_id:
            self._say(p, f"{self.control.holder_name} holds control: only they can switch the dashboard to replay")
            return
        path = p.ui.log_path.value.strip()
        try:
            self.open_replay(path, float(p.ui.speed.value))
        except (LogReadError, ValueError, OSError) as exc:
            self._say(p, f"cannot open {path!r}: {exc}")

    def _play_pause(self) -> None:
        with self.lock:
            if self.replay is None:
                return
            if self.replay.paused:
                self.replay.play(self.clock())
            else:
                self.replay.pause(self.clock())

    def _replay_speed(self, speed: float) -> None:
        with self.lock:
            if self.replay is not None:
                self.replay.set_speed(speed, self.clock())

    def _on_timeline(self, p: _Panel, event: Any) -> None:
        """The operator moved the timeline: note the value now, the render loop seeks (see ``_apply_seeks``).

        Called from an async handler, which viser awaits on its own loop as the browser's value arrives. A
        plain callback would run later in viser's thread pool, when the render loop may already have written
        the playing position back into the slider, and the seek would be lost. Seeking stays with the render
        loop, the one thread that also writes the slider. The render loop's own writes call this too
        (``event.client`` is None) and are ignored.
        """
        if event.client is None:
            return
        p.seek_to_s = float(event.target.value)

    def _apply_seeks(self) -> None:
        for p in list(self.panels.values()):
            off, p.seek_to_s = p.seek_to_s, None
            if off is None:
                continue
            with self.lock:
                if self.replay is not None:
                    self.replay.seek(self.replay_state, off, self.clock())

    # -------------------------------------------------------------------------- loop

    def _refresh_all_panels(self) -> None:
        for p in list(self.panels.values()):
            try:
                self.update_panel(p)
            except Exception:  # a browser that just left
                log.debug("panel refresh failed", exc_info=True)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="dashboard-render", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self.stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _loop(self) -> None:
        period = 1.0 / self.config.scene_rate_hz
        panel_every = max(1, round(self.config.scene_rate_hz / self.config.panel_rate_hz))
        plot_every = panel_every * 2
        tick = 0
        next_t = self.clock()
        while not self.stop_event.is_set():
            try:
                self._apply_seeks()
                self.render_scene()
                if tick % panel_every == 0:
                    self._refresh_all_panels()
                if tick % plot_every == 0:
                    for p in list(self.panels.values()):
                        try:
                            self.update_plots(p)
                        except Exception:
                            log.debug("plot update failed", exc_info=True)
            except Exception:  # the loop must survive one bad frame
                log.exception("render frame failed")
            tick += 1
            next_t += period
            delay = next_t - self.clock()
            if delay < -1.0:
                next_t = self.clock()
            self.stop_event.wait(max(0.0, delay))


class ZenohLink:
    """Subscribes to the shown topics and publishes operator messages for one vehicle."""

    def __init__(self, session: Any, vehicle_id: str, on_message: Callable[[Any], None]) -> None:
        self.session = session
        self.vehicle_id = vehicle_id
        self.decode_errors = 0
        self._subs = []
        for cls in SUBSCRIBED:
            def callback(sample: Any, cls: type = cls) -> None:
                try:
                    on_message(wire.decode(sample.payload.to_bytes(), cls))
                except wire.WireError as exc:
                    self.decode_errors += 1
                    if self.decode_errors <= 5:
                        log.warning("dropped %s: %s", sample.key_expr, exc)
            self._subs.append(session.declare_subscriber(wire.key(vehicle_id, cls.TOPIC), callback))
        self._pubs = {cls: session.declare_publisher(wire.key(vehicle_id, cls.TOPIC))
                      for cls in (wire.OperatorTargets, wire.OperatorCommand)}

    def publish(self, msg: Any) -> None:
        self._pubs[type(msg)].put(wire.encode(msg))

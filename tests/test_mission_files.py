"""Missions and scenarios as files (docs/missions.md): parsing, writing back, one-line errors naming the key, the
shipped files, a scenario file flown by ``blimp scenario FILE``, the dashboard's save and load of the queue."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import pytest

from blimp.config import ConfigError
from blimp.geofence import GeofenceConfig
from blimp.mission_file import (
    Mission,
    MissionStep,
    Target,
    dumps,
    load_mission,
    mission_from_mapping,
    queue_mission,
    shipped_missions,
)
from gcs.missions import LEG_YAWS_RAD, LEGS_NED_M, MissionRunner, Step, _cmd, compile_mission, mission_names
from gcs.missions import load_mission as load_gcs_mission
from studies.scenario_file import load_scenario_file, shipped_scenarios

TAKEOFF = (0.0, 0.0, -2.0)
PREAMBLE = (_cmd("take_lock"), Step("ready", timeout_s=60.0), _cmd("arm"),
            Step("state", "arm", argument="armed", timeout_s=20.0))
BEFORE_FILES = {  # the demo's missions as they were written in gcs/missions.py before they became files
    "hover": (*PREAMBLE, Step("targets", points=(TAKEOFF,)),
              Step("arrive", points=(TAKEOFF,), radius_m=0.3, timeout_s=60.0), Step("wait", timeout_s=10.0)),
    "two_targets": (*PREAMBLE, Step("targets", points=(TAKEOFF,)), Step("arrive", points=(TAKEOFF,), radius_m=0.3),
                    Step("targets", points=LEGS_NED_M, yaws_rad=LEG_YAWS_RAD),
                    Step("arrive", points=LEGS_NED_M[:1], radius_m=0.5, timeout_s=60.0),
                    _cmd("select_controller", "pid"),
                    Step("arrive", points=LEGS_NED_M[1:], radius_m=0.5, timeout_s=60.0),
                    _cmd("land"), Step("state", argument="landed", timeout_s=90.0)),
}
ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_missions_fly_exactly_the_steps_the_demo_flew_before() -> None:
    assert mission_names() == ("hover", "two_targets")
    for name, steps in BEFORE_FILES.items():
        assert compile_mission(load_gcs_mission(name)) == steps, name
        assert MissionRunner(name).steps == steps


def test_every_step_kind_parses_and_writes_back_to_an_equal_mission() -> None:
    text = """
[mission]
name = "tour"
description = "every kind of step"
arm = false
radius_m = 0.4
timeout_s = 45

[[mission.step]]
goto = [1, -2, 1.5]
heading_deg = 90
hold_s = 3.5

[[mission.step]]
queue = [[2.0, 0.0, 2.0], [0.0, 2.0, 1.0]]
heading_deg = ["free", -45.0]

[[mission.step]]
arrive = [0.0, 2.0, 1.0]
radius_m = 0.25
timeout_s = 30.0

[[mission.step]]
controller = "smc"

[[mission.step]]
wait = 2

[[mission.step]]
land = true
timeout_s = 120
"""
    m = mission_from_mapping(tomllib.loads(text)["mission"], controllers=("pid", "smc"))
    assert m == Mission("tour", (
        MissionStep("goto", (Target(1.0, -2.0, 1.5, 90.0),), hold_s=3.5),
        MissionStep("queue", (Target(2.0, 0.0, 2.0, None), Target(0.0, 2.0, 1.0, -45.0))),
        MissionStep("arrive", (Target(0.0, 2.0, 1.0),), radius_m=0.25, timeout_s=30.0),
        MissionStep("controller", controller="smc"), MissionStep("wait", wait_s=2.0),
        MissionStep("land", timeout_s=120.0)), "every kind of step", arm=False, radius_m=0.4, timeout_s=45.0)
    assert mission_from_mapping(tomllib.loads(dumps(m))["mission"]) == m
    steps = compile_mission(m)
    assert steps[0] == Step("targets", points=((1.0, -2.0, -1.5),), yaws_rad=(math.pi / 2,))
    assert steps[1] == Step("arrive", points=((1.0, -2.0, -1.5),), radius_m=0.4, timeout_s=45.0)
    assert steps[2] == Step("wait", timeout_s=3.5)
    assert math.isnan(steps[3].yaws_rad[0]) and steps[3].yaws_rad[1] == pytest.approx(-math.pi / 4)
    assert steps[-2:] == (_cmd("land"), Step("state", argument="landed", timeout_s=120.0))
    for name, path in shipped_missions().items():  # the shipped files round-trip too
        shipped = load_mission(path)
        assert mission_from_mapping(tomllib.loads(dumps(shipped))["mission"], name=name) == shipped


@pytest.mark.parametrize(("body", "expected"), [
    ("[[mission.step]]\ngoto = [1, 0, 2]\nhieght = 3", "mission.step[0].hieght: unknown key in a goto step"),
    ("colour = 'red'\n[[mission.step]]\nwait = 1", "mission.colour: unknown key"),
    ("[[mission.step]]\ngoto = [1, 0, 'two']", "mission.step[0].goto[2]: expected a finite number, got 'two'"),
    ("[[mission.step]]\ngoto = [1, 0]", "mission.step[0].goto: expected [north, east, altitude]"),
    ("[[mission.step]]\nwait = 1\n[[mission.step]]\nland = 'yes'", "mission.step[1].land: expected true"),
    ("arm = 1\n[[mission.step]]\nwait = 1", "mission.arm: expected true or false, got 1"),
    ("[[mission.step]]\ngoto = [30, 0, 2]", "mission.step[0].goto: N 30 E 0 alt 2 m is outside the geofence"),
    ("[[mission.step]]\nqueue = [[0, 0, 1], [0, 0, 12]]", "mission.step[0].queue[1]: N 0 E 0 alt 12 m is outside"),
    ("[[mission.step]]\ngoto = [1, 0, 2]\nland = true", "mission.step[0]: a step has exactly one of"),
    ("[[mission.step]]\ncontroller = 'lqr'", "mission.step[0].controller: unknown controller 'lqr'"),
    ("[[mission.step]]\nqueue = [[0, 0, 1]]\nheading_deg = [0, 0]",
     "mission.step[0].heading_deg: expected a list of 1"),
    ("name = 'x'", "mission.step: expected one or more"),
])
def test_a_bad_mission_file_fails_with_one_line_naming_the_key(tmp_path: Path, body: str, expected: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[mission]\n" + body + "\n")
    with pytest.raises(ConfigError) as info:
        load_gcs_mission(path, GeofenceConfig())  # the demo's check: the station's fence, the registry's controllers
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"mission file {path}: ") and expected in text, text


def test_the_demo_refuses_a_bad_mission_file_before_starting_anything(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from commands import main

    bad = tmp_path / "far.toml"
    bad.write_text("[mission]\n[[mission.step]]\ngoto = [0, 50, 2]\n")
    assert main(["demo", "--headless", "--mission", str(bad), "--log-dir", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"blimp demo: mission file {bad}: mission.step[0].goto: N 0 E 50 alt 2 m is outside the geofence"
    assert not (tmp_path / "out").exists()  # nothing was started
    assert main(["demo", "--headless", "--mission", str(bad), "--scenario", "hover"]) == 2


def test_the_shipped_scenario_files_load_and_bad_ones_name_the_key(tmp_path: Path) -> None:
    files = shipped_scenarios()
    assert {"two_targets", "two_targets_gusty", "hover_outdoor"} <= set(files)
    for path in files.values():
        load_scenario_file(path)
    gusty = load_scenario_file(files["two_targets_gusty"])
    assert gusty.mission == load_mission(ROOT / "config/missions/two_targets.toml")
    assert gusty.wind.steady_ned_m_s == (-0.5, 0.0, 0.0) and [g.start_s for g in gusty.wind.gusts] == [30.0, 60.0]
    assert (gusty.start.mode, gusty.start.altitude_m, gusty.controller) == ("air", 1.0, "mpc")
    outdoor = load_scenario_file(files["hover_outdoor"])
    assert (outdoor.estimator, outdoor.vehicle.name, outdoor.mission.steps[0].hold_s) == ("gps_imu", "finned", 30.0)
    cases = {
        "[scenario.start]\nmode = 'floating'": "scenario.start.mode: expected one of ground, air, got 'floating'",
        "[scenario.wind]\nsteady_ned_m_s = [1, 0]": "scenario.wind.steady_ned_m_s: expected 3 items, got 2",
        "[[scenario.wind.gusts]]\nstart_s = 'soon'\nduration_s = 1\namplitude_ned_m_s = [1, 0, 0]":
            "scenario.wind.gusts[0].start_s: expected a number, got 'soon'",
        "estimator = 'radar'": "scenario.estimator: expected one of vicon, truth, gps_imu, got 'radar'",
        "windd = 3": "scenario.windd: unknown key",
        "[scenario.mission]\n[[scenario.mission.step]]\ngoto = [2000, 0, 2]":
            "scenario.mission.step[0].goto: N 2000 E 0 alt 2 m is outside the geofence",
    }
    for body, expected in cases.items():
        path = tmp_path / "bad_scenario.toml"
        mission = "" if "scenario.mission" in body else "mission = '../missions/hover.toml'\n"
        path.write_text(f"[scenario]\n{mission}{body}\n".replace("../missions/hover.toml",
                                                                 str(ROOT / "config/missions/hover.toml")))
        with pytest.raises(ConfigError) as info:
            load_scenario_file(path)
        text = str(info.value)
        assert "\n" not in text and text.startswith(f"scenario file {path}: ") and expected in text, text


SHORT = """[scenario]
name = "short_hop"
duration_s = {duration}
controller = "pid"
[scenario.start]
mode = "air"
altitude_m = 1.0
[scenario.mission]
[[scenario.mission.step]]
goto = [0.6, 0.0, 1.3]
timeout_s = {timeout}
hold_s = 2.0
"""


def test_blimp_scenario_flies_a_scenario_file_and_fails_when_its_mission_does(tmp_path: Path) -> None:
    from studies.scenario_cli import main

    ok = tmp_path / "hop.toml"
    ok.write_text(SHORT.format(duration=40.0, timeout=30.0))
    lines: list[str] = []
    import studies.scenario_cli as cli

    assert cli.run_file(ok, None, tmp_path / "out", plots=False, print_fn=lines.append) == 0, lines
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["mission_verdict"] == "complete" and m["controller"] == "pid"
    assert any("arrive within 0.5 m of (0.6, 0, alt 1.3)" in s for s in m["mission_steps"])
    assert 2.0 < m["flight_s"] < 30.0  # the mission's end ended the flight, not the 40 s duration
    late = tmp_path / "late.toml"
    late.write_text(SHORT.format(duration=40.0, timeout=0.5))
    assert cli.run_file(late, None, tmp_path / "late", plots=False, print_fn=lines.append) == 1
    assert "did not arrive within 0.5 m" in json.loads((tmp_path / "late" / "metrics.json").read_text())[
        "mission_verdict"]
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nmission = 3\n")
    assert main([str(bad), "--no-plots"]) == 2


def test_the_dashboard_saves_its_queue_as_a_mission_and_loads_one_back(tmp_path: Path) -> None:
    import viser

    from web.app import Dashboard, DashboardConfig
    from web.scene import Box

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        fence = Box((-5.0, -5.0, -4.0), (5.0, 5.0, 0.0))
        dash = Dashboard(server, DashboardConfig(geofence=fence, mission_dir=tmp_path / "missions"), publish=None)
        dash.draft_queue = [(1.0, 2.0, -1.5), (-3.0, 0.5, -2.0)]
        dash.headings = {(-3.0, 0.5, -2.0): math.pi}
        path = dash.save_queue("evening", "alice")
        assert path == tmp_path / "missions" / "evening.toml"
        saved = load_mission(path)
        assert [t.ned_m for t in saved.targets()] == dash.draft_queue
        assert [t.heading_deg for t in saved.targets()] == [None, 180.0]
        compiled = compile_mission(saved)  # a saved queue is a mission the demo flies (--mission FILE)
        assert [s.kind for s in compiled[4:]] == ["targets", "arrive", "targets", "arrive"]
        msg, skipped = dash.mission_targets("evening.toml")
        assert (msg.action, msg.points_ned_m, skipped) == ("replace", tuple(dash.draft_queue), "")
        assert math.isnan(msg.yaw_rad[0]) and msg.yaw_rad[1] == pytest.approx(math.pi)
        (tmp_path / "missions" / "far.toml").write_text(dumps(queue_mission("far", [(0.0, 9.0, -1.0)])))
        with pytest.raises(ConfigError, match=r"mission\.step\[0\]\.goto: N 0 E 9 alt 1 m is outside the geofence"):
            dash.mission_targets("far")
        (tmp_path / "missions" / "tt.toml").write_text((ROOT / "config/missions/two_targets.toml").read_text())
        msg, skipped = dash.mission_targets("tt")
        assert msg.points_ned_m == ((0.0, 0.0, -2.0), *LEGS_NED_M) and skipped == "controller, land"
        for name in ("../escape", "a/b", ""):
            with pytest.raises(ValueError, match="mission name"):
                dash.save_queue(name)
        dash.draft_queue = []
        with pytest.raises(ValueError, match="queue is empty"):
            dash.save_queue("empty")
    finally:
        server.stop()


def test_a_campaign_takes_its_fixed_targets_from_a_mission_file(tmp_path: Path) -> None:
    from studies.campaign.spec import SpecError, load_spec

    spec = tmp_path / "c.toml"
    tt = ROOT / "config/missions/two_targets.toml"
    spec.write_text(f"[campaign]\nname = 'c'\n[campaign.mission]\nfile = '{tt}'\n")
    assert load_spec(spec).mission.points == ((0.0, 0.0, 2.0), (3.0, 0.0, 2.0), (0.0, 0.0, 1.5))
    (tmp_path / "m.toml").write_text("[mission]\n[[mission.step]]\ngoto = [1, 1, 'high']\n")
    spec.write_text("[campaign]\nname = 'c'\n[campaign.mission]\nfile = 'm.toml'\n")
    with pytest.raises(SpecError, match=r"campaign\.mission\.file: mission file .*m\.toml: mission\.step\[0\]\.goto"):
        load_spec(spec)

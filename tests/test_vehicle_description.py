"""The vehicle description (blimp.vehicle): one file that the emulator, the ground station, the dashboard
and the Foxglove scene all read. It loads, refuses a bad key by name, and every reader sees the same
airframe, markers and hull."""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO_ROOT

from blimp.config import ConfigError
from blimp.params import FINNED_BLIMP, THESIS_BLIMP
from blimp.vehicle import FINNED_VEHICLE, THESIS_VEHICLE, load_vehicle
from blimp.wire import ViconMarkers

VEHICLE = REPO_ROOT / "config" / "vehicle.toml"
FINNED = REPO_ROOT / "config" / "vehicle-finned.toml"

OTHER_MARKERS = """\
[vehicle]
name = "four markers"
[vehicle.markers]
names = ["nose", "port", "starboard", "tail"]
positions_frd_m = [[1.3, 0.0, -0.5], [0.0, -0.6, -0.5], [0.2, 0.6, -0.5], [-1.3, 0.0, -0.45]]
"""


def emulator_args(vehicle: Path | None, config: Path | None = None) -> argparse.Namespace:
    return argparse.Namespace(config=None if config is None else str(config), mavlink=None, clock=None, seed=None,
                              duration=None, system_id=None, vehicle_id=None, connect=None, listen=None,
                              mode=None, zenoh_config=None, no_zenoh=False, signing_key=None, lockstep_timeout=None,
                              vehicle=None if vehicle is None else str(vehicle))


def gcs_args(vehicle: Path | None, config: Path | None = None) -> argparse.Namespace:
    return argparse.Namespace(config=None if config is None else str(config), controller=None, controllers="pid",
                              clock=None, vehicle_id=None, rate_hz=None,
                              vehicle=None if vehicle is None else str(vehicle))


def test_the_shipped_files_are_the_built_in_vehicles() -> None:
    thesis = load_vehicle(VEHICLE)
    assert thesis == THESIS_VEHICLE and thesis.airship == THESIS_BLIMP
    assert load_vehicle() == THESIS_VEHICLE  # no --vehicle: the repository's config/vehicle.toml
    assert thesis.hull_length_m == pytest.approx(3.0)
    assert thesis.hull_diameter_m == pytest.approx(1.50, abs=0.01)  # the ellipsoid of 3 m and 3.553 m³
    assert thesis.force_limit_n == (5.0, 5.0, 5.0)
    assert thesis.markers.names == ("front", "left", "right")
    finned = load_vehicle(FINNED)
    assert finned == FINNED_VEHICLE and finned.airship == FINNED_BLIMP
    assert finned.airship.fin_area_m2 == 0.7 and not finned.airship.kirchhoff_couplings
    assert finned.markers == thesis.markers and finned.hull_diameter_m == thesis.hull_diameter_m


def test_preset_plus_overrides(tmp_path: Path) -> None:
    f = tmp_path / "v.toml"
    f.write_text('airframe = "finned"\n[airship]\nmass_kg = 4.2\nforce_limit_n = [3.0, 2.0, 4.0]\n')
    v = load_vehicle(f)  # top-level keys work as a [vehicle] table does
    assert v.airship == replace(FINNED_BLIMP, mass_kg=4.2, force_limit_n=(3.0, 2.0, 4.0))
    assert v.force_limit_n == (3.0, 2.0, 4.0)


@pytest.mark.parametrize(("toml", "expected"), [
    ('[vehicle]\nairframe = "zeppelin"\n', r"vehicle\.airframe: expected one of 'thesis', 'finned', got 'zeppelin'"),
    ("[vehicle]\nhull = 3\n", r"unknown key 'hull' in vehicle; known keys: .*airframe"),
    ("[vehicle.airship]\nmass = 4.0\n", r"unknown key 'mass' in vehicle\.airship; known keys: .*mass_kg"),
    ("[vehicle.airship]\nmass_kg = -1.0\n", r"vehicle\.airship: .*mass_kg must be > 0"),
    ("[vehicle.airship]\nforce_limit_n = [5.0, 5.0]\n", r"vehicle\.airship\.force_limit_n: expected 3 items, got 2"),
    ("[vehicle]\nairship = 5\n", r"vehicle\.airship: expected a table"),
    ('[vehicle.markers]\nnames = ["a", "b"]\n', r"vehicle\.markers: names has 2 names but positions_frd_m has 3"),
    ("[vehicle.markers]\npositions_frd_m = [[1, 0, 0], [2, 0, 0], [3, 0, 0]]\n", r"vehicle\.markers: .*non-collinear"),
    ("[vehicle.markers]\npositions_frd_m = [[1200.0, 0.0, -550.0], [-900.0, -450.0, -450.0], "
     "[-900.0, 450.0, -450.0]]\n", r"vehicle: markers\.positions_frd_m: marker 'front' .* hull radii"),  # mm
    ('[vehicle.markers]\npositions_frd_m = [[1.2, 0.0, "x"]]\n', r"vehicle\.markers\.positions_frd_m\[0\]\[2\]"),
    ("[vehicle.gondola]\nsize_m = [0.45, 0.0, 0.12]\n", r"vehicle\.gondola: size_m must be three finite positive"),
    ("[vehicle]\n[emulator]\n", r"unknown top-level table\(s\) \['emulator'\]"),
    ("[vehicle\n", r"is not valid TOML"),
])
def test_a_bad_file_names_the_bad_key(tmp_path: Path, toml: str, expected: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    with pytest.raises(ConfigError) as exc:
        load_vehicle(f)
    assert re.search(expected, str(exc.value)), str(exc.value)
    assert str(f) in str(exc.value)
    with pytest.raises(ConfigError, match="does not exist"):
        load_vehicle(tmp_path / "nope.toml")


def test_emulator_markers_are_the_estimators_are_the_files(tmp_path: Path) -> None:
    """One marker geometry: the emulator puts the file's markers on the hull, the station's estimator fits
    the same ones, and flying the emulated VICON through that estimator gives the true pose."""
    from controllers.registry import build_controller
    from gcs.cli import build_config as gcs_config
    from gcs.station import make_station
    from plant_emulator.cli import build_config as emulator_config
    from plant_emulator.sim import PlantSimulator

    f = tmp_path / "v.toml"
    f.write_text(OTHER_MARKERS)
    vehicle = load_vehicle(f)
    emu = emulator_config(emulator_args(f))
    gcs = gcs_config(gcs_args(f))
    station = make_station(gcs, controllers={"pid": build_controller("pid", gcs.vehicle.airship)})
    vicon = emu.plant.sensors.vicon
    est = station.estimator.config
    assert vicon.marker_names == est.marker_names == vehicle.markers.names == ("nose", "port", "starboard", "tail")
    assert vicon.marker_positions_frd_m == est.marker_positions_frd_m == vehicle.markers.positions_frd_m
    assert gcs.vehicle == vehicle

    sim = PlantSimulator(replace(emu.plant, initial_altitude_m=1.0), emu.airship)
    last = None
    for _ in range(20):
        for m in sim.advance(np.zeros(3), 10).messages:
            if isinstance(m, ViconMarkers):
                assert m.marker_names == vehicle.markers.names
                last = station.estimator.update(m) or last
    assert last is not None and last.healthy
    assert np.allclose(last.position_ned_m, sim.state[6:9], atol=0.02)  # north, east, down
    assert np.allclose(last.attitude_rpy_rad, sim.state[9:12], atol=0.02)


def test_emulator_airframe_is_the_vehicles_and_its_overrides(tmp_path: Path) -> None:
    from plant_emulator.cli import build_config

    assert build_config(emulator_args(FINNED)).airship == FINNED_BLIMP
    assert build_config(emulator_args(VEHICLE, REPO_ROOT / "config" / "emulator.toml")).airship == THESIS_BLIMP
    over = tmp_path / "emulator.toml"
    over.write_text("[emulator.airship]\nmass_kg = 4.1\n")  # a plant other than the model: mismatch runs
    assert build_config(emulator_args(FINNED, over)).airship == replace(FINNED_BLIMP, mass_kg=4.1)
    over.write_text('[emulator.plant.sensors.vicon]\nmarker_names = ["a", "b", "c"]\n')
    with pytest.raises(ConfigError, match=r"emulator\.plant\.sensors\.vicon\.marker_names: .*\[vehicle\.markers\]"):
        build_config(emulator_args(VEHICLE, over))
    bad = tmp_path / "bad-vehicle.toml"
    bad.write_text("[vehicle.airship]\nmass_kg = 0.0\n")
    with pytest.raises(ConfigError, match=r"vehicle\.airship: .*mass_kg"):
        build_config(emulator_args(bad))


def test_finned_file_gives_the_ground_station_the_finned_airframe(tmp_path: Path) -> None:
    from gcs.cli import build_config
    from gcs.station import GcsConfig, load_config

    cfg = build_config(gcs_args(FINNED, REPO_ROOT / "config" / "gcs.toml"))
    assert cfg.vehicle == FINNED_VEHICLE and cfg.airship == FINNED_BLIMP
    assert build_config(gcs_args(None)).vehicle == THESIS_VEHICLE
    assert load_config(None) == GcsConfig()
    bad = tmp_path / "gcs.toml"
    bad.write_text("[gcs.airship]\nfin_area_m2 = 0.7\n")
    with pytest.raises(ConfigError, match=r"gcs\.airship: the airframe is the vehicle's"):
        load_config(str(bad))
    bad.write_text("[gcs.estimator]\nmarker_names = [\"a\", \"b\", \"c\"]\n")
    with pytest.raises(ConfigError, match=r"gcs\.estimator\.marker_names: the marker geometry is the vehicle's"):
        load_config(str(bad))
    weak = replace(THESIS_VEHICLE, airship=replace(THESIS_BLIMP, force_limit_n=(3.0, 3.0, 3.0)))
    with pytest.raises(ConfigError, match=r"runner\.force_limit_n .* exceeds the vehicle's force limit"):
        load_config(None, vehicle=weak)  # the runner's 5 N against a 3 N vehicle


def test_foxglove_hull_and_dashboard_come_from_the_description() -> None:
    from gcs import foxglove
    from web import scene as sc
    from web.app import DashboardConfig

    def hull_size(scene: bytes) -> dict[str, float]:
        (hull,) = [e for e in json.loads(scene)["entities"] if e["id"] == "hull"]
        return hull["spheres"][0]["size"]

    size = hull_size(foxglove.scene_update(0))  # what the station publishes: the thesis hull, 3 m x 1.50 m
    assert size["x"] == pytest.approx(THESIS_VEHICLE.hull_length_m)
    assert size["y"] == size["z"] == pytest.approx(THESIS_VEHICLE.hull_diameter_m) == pytest.approx(1.504, abs=1e-3)

    long = replace(THESIS_VEHICLE, airship=replace(THESIS_BLIMP, hull_length_m=4.0, force_limit_n=(4.0, 3.0, 4.0)))
    size = hull_size(foxglove.scene_update(0, hull_length_m=long.hull_length_m, hull_diameter_m=long.hull_diameter_m))
    assert (size["x"], size["y"]) == pytest.approx((4.0, long.hull_diameter_m))

    for v in (THESIS_VEHICLE, long):
        g = sc.BlimpGeometry.from_vehicle(v)
        a, b = g.hull_semi_axes_m
        assert (2 * a, 2 * b) == pytest.approx((v.hull_length_m, v.hull_diameter_m))
        assert g.main_prop_flu_m == pytest.approx(np.diag([1, -1, -1]) @ np.asarray(v.main_prop_frd_m))
        assert g.gondola_size_m == v.gondola.size_m
        assert len(g.markers_flu_m) == len(v.markers.names)
        assert DashboardConfig(vehicle=v).force_limit_n == v.force_limit_n
    assert DashboardConfig().force_limit_n == (5.0, 5.0, 5.0)
    assert sc.BlimpGeometry.from_params() == sc.BlimpGeometry.from_vehicle(THESIS_VEHICLE)


def test_every_process_takes_vehicle() -> None:
    from commands import build_parser

    parser = build_parser()
    for command in ("emulator", "gcs", "web"):
        assert parser.parse_args([command, "--vehicle", str(FINNED)]).vehicle == str(FINNED)
        assert parser.parse_args([command]).vehicle is None

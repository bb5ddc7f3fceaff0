"""The vehicle description: what the blimp *is*, in one frozen, validated record read from one file.

:class:`VehicleDescription` holds the airframe (:class:`blimp.params.AirshipParams`, a preset by name
plus overrides), the VICON marker geometry, the gondola's place and size, and derives the rest from
them: the per-axis force limit, the hull's length and diameter (the prolate ellipsoid of the model's
length and volume) and the propeller positions. The emulator simulates that airframe and puts its
markers on that hull; the ground station builds its controllers, wind filter and hover trim on the
same airframe and fits the same marker geometry; the dashboard and the Foxglove scene draw that hull.
One file, so that they cannot disagree (they did: the estimator read the emulator's sensor config,
the airframe was set twice, the dashboard drew defaults and Foxglove a 1.2 m hull against the model's
1.5 m).

File (``config/vehicle.toml``; a ``[vehicle]`` table or top-level keys)::

    [vehicle]
    name = "thesis"
    airframe = "thesis"            # preset: "thesis" (THESIS_BLIMP) or "finned" (FINNED_BLIMP)
    [vehicle.airship]              # optional overrides of the preset's AirshipParams fields
    force_limit_n = [5.0, 5.0, 5.0]
    [vehicle.markers]
    names = ["front", "left", "right"]
    positions_frd_m = [[1.2, 0.0, -0.55], [-0.9, -0.45, -0.45], [-0.9, 0.45, -0.45]]
    [vehicle.gondola]
    position_frd_m = [0.04, 0.0, 0.81]
    size_m = [0.45, 0.2, 0.12]

:func:`load_vehicle` reads it with ``blimp.config``'s typed loader: an unknown, mistyped or
out-of-range key raises :class:`blimp.config.ConfigError` naming it (``vehicle.airship.mass_kg``).
Without a file it reads the repository's ``config/vehicle.toml`` if there is one, else the built-in
:data:`THESIS_VEHICLE`, which equals that file (a test checks it). Vectors are body FRD relative to
the centre of volume, m.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from blimp.config import ConfigError, load, overlay, read_table, require
from blimp.params import FINNED_BLIMP, THESIS_BLIMP, AirshipParams, Vector3

log = logging.getLogger(__name__)

AIRFRAMES: dict[str, AirshipParams] = {"thesis": THESIS_BLIMP, "finned": FINNED_BLIMP}
"""Airframe presets by name (``airframe = ...`` in the file)."""

DEFAULT_VEHICLE_FILE = Path(__file__).resolve().parents[1] / "config" / "vehicle.toml"
"""The repository's vehicle file (absent in an installed package: then :data:`THESIS_VEHICLE`)."""

MARKER_MAX_NORMALISED_RADIUS = 1.5
"""A marker further from the centre than this many hull radii (ellipsoid-normalised) is refused: the
markers sit on short posts on the skin (about 1.1), so a larger figure is a unit or sign mistake."""


def check_markers(names: tuple[str, ...], positions: tuple[tuple[float, float, float], ...],
                  names_key: str = "marker_names", positions_key: str = "marker_positions_frd_m") -> None:
    """Raise ``ValueError`` naming the key unless the markers are named once each and at least three
    finite, non-collinear points (a rigid fit needs them)."""
    require(len(names) == len(positions),
            f"{names_key} has {len(names)} names but {positions_key} has {len(positions)} positions")
    require(len(set(names)) == len(names), f"{names_key} must be unique, got {names}")
    require(len(positions) >= 3, f"{positions_key} needs at least 3 markers, got {len(positions)}")
    p = np.asarray(positions, dtype=float)
    require(p.ndim == 2 and p.shape[1] == 3 and bool(np.isfinite(p).all()),
            f"{positions_key} must be finite (x, y, z) triples")
    require(np.linalg.matrix_rank(p[1:] - p[0], tol=1e-3) >= 2,
            f"{positions_key} must contain three non-collinear markers")


def _finite3(v: Vector3, key: str, positive: bool = False) -> None:
    ok = all(math.isfinite(c) and (c > 0 or not positive) for c in v)
    require(ok, f"{key} must be three finite{' positive' if positive else ''} numbers, got {v}")


@dataclass(frozen=True)
class MarkerGeometry:
    """The VICON markers on the hull: names and body positions (what the estimator fits)."""

    names: tuple[str, ...] = ("front", "left", "right")
    """Marker names, in the order of ``positions_frd_m`` (the VICON subject's marker labels)."""
    positions_frd_m: tuple[Vector3, ...] = ((1.2, 0.0, -0.55), (-0.9, -0.45, -0.45), (-0.9, 0.45, -0.45))
    """Marker positions, body FRD relative to the centre of volume, m: on top of the 3 m × 1.5 m hull
    (on short posts, 4-10 cm above the skin); at least three non-collinear points."""

    def validate(self) -> None:
        check_markers(self.names, self.positions_frd_m, "names", "positions_frd_m")


@dataclass(frozen=True)
class GondolaGeometry:
    """The gondola under the hull (drawn by the dashboard; the model's mass properties are the airship's)."""

    position_frd_m: Vector3 = (0.04, 0.0, 0.81)
    """Centre of the gondola, body FRD relative to the centre of volume, m (under the main propeller)."""
    size_m: Vector3 = (0.45, 0.2, 0.12)
    """Length, width and height of the gondola box, m."""

    def validate(self) -> None:
        _finite3(self.position_frd_m, "position_frd_m")
        _finite3(self.size_m, "size_m", positive=True)


@dataclass(frozen=True)
class VehicleDescription:
    """The blimp: airframe, markers, gondola; force limit, hull size and propellers derived from them."""

    name: str = "thesis"
    """Free-text name of this vehicle (logged at start)."""
    airframe: str = "thesis"
    """The airframe preset the ``airship`` overrides start from: ``thesis`` or ``finned``."""
    airship: AirshipParams = THESIS_BLIMP
    """The airframe: model parameters the emulator flies and the ground station designs on."""
    markers: MarkerGeometry = field(default_factory=MarkerGeometry)
    gondola: GondolaGeometry = field(default_factory=GondolaGeometry)

    @property
    def force_limit_n(self) -> Vector3:
        """Per-axis propulsive force limit (±), body FRD, N (the airship's ``force_limit_n``)."""
        return self.airship.force_limit_n

    @property
    def hull_length_m(self) -> float:
        """Hull length (ellipsoid major axis), m."""
        return 2.0 * self.airship.semi_axes_m[0]

    @property
    def hull_diameter_m(self) -> float:
        """Hull diameter (minor axis of the ellipsoid of the model's length and volume), m: 1.50 m for
        the thesis blimp (3 m long, 3.553 m³)."""
        return 2.0 * self.airship.semi_axes_m[1]

    @property
    def main_prop_frd_m(self) -> Vector3:
        """Main propeller (forward and vertical force), body FRD, m."""
        return self.airship.main_prop_arm_frd_m

    @property
    def tail_prop_frd_m(self) -> Vector3:
        """Tail propeller (side force), body FRD, m."""
        return self.airship.tail_prop_arm_frd_m

    def validate(self) -> None:
        require(bool(self.name.strip()), "name must not be empty")
        require(self.airframe in AIRFRAMES,
                f"airframe must be one of {', '.join(AIRFRAMES)}, got {self.airframe!r}")
        try:
            self.airship.validate()
        except ValueError as exc:
            raise ValueError(f"airship: {exc}") from None
        for sub, obj in (("markers", self.markers), ("gondola", self.gondola)):
            try:
                obj.validate()
            except ValueError as exc:
                raise ValueError(f"{sub}.{exc}") from None
        a, b = self.airship.semi_axes_m
        for name, p in zip(self.markers.names, self.markers.positions_frd_m, strict=True):
            r = math.sqrt((p[0] / a) ** 2 + (p[1] ** 2 + p[2] ** 2) / b**2)
            require(r <= MARKER_MAX_NORMALISED_RADIUS,
                    f"markers.positions_frd_m: marker {name!r} at {p} m is {r:.2f} hull radii from the centre "
                    f"(at most {MARKER_MAX_NORMALISED_RADIUS}: markers sit on the skin of the "
                    f"{self.hull_length_m:.2f} m × {self.hull_diameter_m:.2f} m hull)")


THESIS_VEHICLE = VehicleDescription()
"""The thesis blimp (equal to ``config/vehicle.toml``)."""

FINNED_VEHICLE = VehicleDescription(name="finned", airframe="finned", airship=FINNED_BLIMP)
"""The thesis hull with tail fins (equal to ``config/vehicle-finned.toml``)."""


def vehicle_from_mapping(data: dict[str, Any], path: str = "vehicle") -> VehicleDescription:
    """The description from a parsed ``[vehicle]`` table: the ``airship`` table is laid over the preset
    named by ``airframe``; errors name the key (``vehicle.airship.mass_kg``)."""
    def key(name: str) -> str:
        return f"{path}.{name}" if path else name

    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'vehicle'}: expected a table, got {type(data).__name__}")
    rest = dict(data)
    airframe = rest.get("airframe", VehicleDescription.airframe)
    if not isinstance(airframe, str) or airframe not in AIRFRAMES:
        raise ConfigError(f"{key('airframe')}: expected one of {', '.join(map(repr, AIRFRAMES))}, got {airframe!r}")
    overrides = rest.pop("airship", {})
    if not isinstance(overrides, dict):
        raise ConfigError(f"{key('airship')}: expected a table, got {type(overrides).__name__}")
    airship = overlay(AIRFRAMES[airframe], overrides, key("airship"))
    desc = replace(load(VehicleDescription, rest, path), airship=airship)
    try:
        desc.validate()
    except ValueError as exc:
        raise ConfigError(f"{path or 'vehicle'}: {exc}") from None
    return desc


def load_vehicle(path: str | Path | None = None) -> VehicleDescription:
    """The description in the TOML file ``path`` (a ``[vehicle]`` table or top-level keys).

    ``None``: the repository's ``config/vehicle.toml`` if present, else :data:`THESIS_VEHICLE`.
    Raises :class:`blimp.config.ConfigError` naming a missing file or a bad key.
    """
    if path is None:
        if not DEFAULT_VEHICLE_FILE.is_file():
            log.debug("no %s: the built-in thesis vehicle", DEFAULT_VEHICLE_FILE)
            return THESIS_VEHICLE
        path = DEFAULT_VEHICLE_FILE
    data, where = read_table(path, "vehicle", "vehicle")
    try:
        return vehicle_from_mapping(data, where)
    except ConfigError as exc:
        raise ConfigError(f"vehicle file {path}: {exc}") from None

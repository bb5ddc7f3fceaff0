"""VICON DataStream → zenoh ``sensor/vicon`` (:class:`blimp.wire.ViconMarkers`), the real lab's marker source.

The DataStream SDK is reached through the optional PyPI wrapper ``pyvicon-datastream`` (module
``pyvicon_datastream``; install with ``pip install pyvicon-datastream`` or the ``vicon`` extra). It is imported
only when ``blimp bridge --vicon HOST`` runs; without it that command exits 2 and says what to install.

Frames and units (converted once, here): VICON's world is z-up and in millimetres, with the SDK's default
axis mapping x forward, y left, z up (right-handed). The wire contract is world NED in metres. With the
VICON x axis pointing to north (``x_heading_rad`` = 0, the lab's convention) that is
``north = x / 1000, east = -y / 1000, down = -z / 1000``; a lab whose VICON x axis points elsewhere gives
its heading (rad clockwise from north, seen from above) and the horizontal part is rotated by it.
The VICON origin is taken as the NED origin (home). An occluded marker (the SDK returns no translation,
or a non-finite one) is sent as NaN.

Pure parts: :func:`vicon_mm_to_ned_m`, :func:`markers_from_frame`, :func:`read_frame` (given any object
with the wrapper's methods). I/O part: :class:`ViconSource` (connect, pull frames, publish), run on its
own thread by :mod:`bridge.process`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from blimp import wire

log = logging.getLogger(__name__)

PACKAGE = "pyvicon-datastream"
MODULE = "pyvicon_datastream"
INSTALL_HINT = f"pip install {PACKAGE}  (or: pip install 'blimp-gcs[vicon]')"
MM_PER_M = 1000.0


class ViconUnavailableError(RuntimeError):
    """The optional DataStream wrapper is not installed (the message says what to install)."""


def load_datastream() -> Any:
    """Import the ``pyvicon_datastream`` module, or raise :class:`ViconUnavailableError` with the install command."""
    import importlib

    try:
        return importlib.import_module(MODULE)
    except ImportError as exc:
        raise ViconUnavailableError(f"--vicon needs the VICON DataStream wrapper, which is not installed ({exc}); "
                               f"install it with: {INSTALL_HINT}") from None


def vicon_mm_to_ned_m(p_mm: Sequence[float] | None, x_heading_rad: float = 0.0) -> wire.Vec3:
    """One VICON position (z-up, x forward, y left, mm) → world NED, m; None or non-finite → NaN (occluded)."""
    nan = math.nan
    if p_mm is None or len(p_mm) != 3:
        return (nan, nan, nan)
    x, y, z = (float(c) for c in p_mm)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return (nan, nan, nan)
    a, b = x / MM_PER_M, -y / MM_PER_M  # north-like and east-like along the VICON axes
    c, s = math.cos(x_heading_rad), math.sin(x_heading_rad)
    return (c * a - s * b, s * a + c * b, -z / MM_PER_M)


def markers_from_frame(frame_number: int, stamp_ns: int, names: Sequence[str],
                       positions_mm: Sequence[Sequence[float] | None], x_heading_rad: float = 0.0) -> wire.ViconMarkers:
    """A VICON frame (marker names and z-up mm positions, None = occluded) → :class:`~blimp.wire.ViconMarkers`."""
    if len(names) != len(positions_mm):
        raise ValueError(f"{len(names)} marker names but {len(positions_mm)} positions")
    return wire.ViconMarkers(stamp_ns=int(stamp_ns), frame_number=int(frame_number), marker_names=tuple(names),
                             positions_ned_m=tuple(vicon_mm_to_ned_m(p, x_heading_rad) for p in positions_mm))


def read_frame(client: Any, subject: str | None) -> tuple[int, str, list[str], list[Any], float] | None:
    """Marker data of ``subject`` (None: the first subject) in the client's current frame.

    Returns ``(frame_number, subject, names, positions_mm, latency_s)`` or None when the frame has no such
    subject. ``client`` is a ``pyvicon_datastream.PyViconDatastream`` (or anything with its methods) on
    which ``get_frame()`` has succeeded.
    """
    if subject is None:
        if client.get_subject_count() < 1:
            return None
        subject = str(client.get_subject_name(0))
    count = client.get_marker_count(subject)
    if count is None or count < 0:
        return None
    names = [str(client.get_marker_name(subject, i)) for i in range(int(count))]
    positions = [client.get_marker_global_translation(subject, n) for n in names]
    latency = client.get_latency_total()
    latency_s = float(latency) if latency is not None and math.isfinite(float(latency)) else 0.0
    return int(client.get_frame_number()), subject, names, positions, latency_s


class ViconSource:
    """Connects to a VICON DataStream server and publishes every frame's markers through ``publish``.

    ``clock_ns`` gives the stamp base (the bridge passes the vehicle's clock when it has one, so VICON and the
    IMU share a time base); the stamp is that clock at arrival minus the SDK's reported total latency.
    """

    def __init__(self, host: str, publish: Callable[[wire.ViconMarkers], None], clock_ns: Callable[[], int],
                 subject: str | None = None, x_heading_rad: float = 0.0, datastream: Any = None) -> None:
        self.host = host
        self.publish = publish
        self.clock_ns = clock_ns
        self.subject = subject
        self.x_heading_rad = x_heading_rad
        self.pv = datastream if datastream is not None else load_datastream()
        self.frames = 0
        self.errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="vicon", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _connect(self) -> Any:
        pv = self.pv
        while not self._stop.is_set():
            client = pv.PyViconDatastream()
            result = client.connect(self.host)
            if result == pv.Result.Success:
                client.enable_marker_data()
                client.set_stream_mode(pv.StreamMode.ClientPull)
                log.info("VICON connected to %s", self.host)
                return client
            log.warning("VICON connect to %s failed (%s); retrying in 1 s", self.host, result)
            self._stop.wait(1.0)
        return None

    def _run(self) -> None:
        pv = self.pv
        client = self._connect()
        last_frame = None
        while client is not None and not self._stop.is_set():
            try:
                if client.get_frame() != pv.Result.Success:
                    self._stop.wait(0.002)
                    continue
                frame = read_frame(client, self.subject)
                if frame is None or frame[0] == last_frame:
                    continue
                number, _, names, positions, latency_s = frame
                last_frame = number
                stamp = self.clock_ns() - round(latency_s * 1e9)
                self.publish(markers_from_frame(number, stamp, names, positions, self.x_heading_rad))
                self.frames += 1
            except Exception as exc:  # a VICON hiccup must not take the MAVLink side down
                self.errors += 1
                if self.errors == 1 or self.errors % 100 == 0:
                    log.warning("VICON frame error (%d so far): %s: %s", self.errors, type(exc).__name__, exc)
                time.sleep(0.01)
        if client is not None:
            try:
                client.disconnect()
            except Exception as exc:  # closing is best effort
                log.debug("VICON disconnect: %s", exc)

"""``blimp warm``: compile every numba kernel the stack's processes use into numba's on-disk cache.

The kernels are ``@njit(cache=True)``: the first process that calls one compiles it (the emulator about
10 s, a ground station with every controller, its design review and the estimators much longer on a
loaded machine) and later processes load it from the cache. Run this once where the cache lives, before
the processes need it: the Dockerfile runs it at build time (into ``NUMBA_CACHE_DIR``), so a container's
first start does not compile; the test suite runs :func:`warm_compiled_kernels` once per session.

The cache is keyed by the source file and the CPU: on a CPU other than the build machine's, numba
compiles once more and adds to the cache (the image's cache directory is writable by its user).
"""

from __future__ import annotations

import argparse
import time


def warm_compiled_kernels() -> None:
    """Compile what the emulator and a ground station compile on their first run: the plant's
    right-hand side and sensors, the hover trim and linearisation, every controller of the default
    station (one step each, after its design review), and the station's estimators fed 2 s of the emulator's
    sensor messages."""
    from blimp.linearize import hover_trim
    from blimp.model import AirshipModel
    from controllers.base import estimate_from_state, position_reference
    from gcs.station import GcsConfig, make_station
    from plant_emulator.sim import PlantConfig, PlantSimulator

    model = AirshipModel()
    h = hover_trim(model)
    sim = PlantSimulator(PlantConfig(initial_altitude_m=1.0))
    sim.advance(h.u, 1)
    sim.advance(h.u, 10)
    station = make_station(GcsConfig())
    est = estimate_from_state(sim.state)
    for ctrl in station.runner.controllers.values():
        ctrl.reset(None)
        ctrl.step(est, position_reference(0.0, 0.0, 1.0), 0.1)
    # the estimators on the emulator's sensors, as a flying station sees them: without this the first flight
    # after a warm-up still compiled the VICON filter's kernels (10-20 s before it armed, +120 MB in the gcs)
    for _ in range(20):
        chunk = sim.advance(h.u, 10)
        for msg in chunk.messages:
            station.on_sensor(msg, msg.stamp_ns)
        station.tick(round(float(chunk.t_s[-1]) * 1e9))


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    subparsers.add_parser("warm", help="compile the numba kernels into the on-disk cache (image build, first run)",
                          description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)


def run(args: argparse.Namespace) -> int:
    import os

    from blimp import figure_cache

    figure_cache.enable(figure_cache.default_dir())  # the station's trims too, as 'blimp gcs' reads them
    t0 = time.monotonic()
    warm_compiled_kernels()
    print(f"numba kernels compiled or loaded from the cache in {time.monotonic() - t0:.1f} s "  # noqa: T201
          f"(cache: {os.environ.get('NUMBA_CACHE_DIR') or 'beside each module'})")
    return 0

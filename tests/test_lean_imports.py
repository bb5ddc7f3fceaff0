"""Heavy modules are imported only by the code that uses them (issue 15, memory).

Each check runs a fresh interpreter: it parses the process's real command line through the ``blimp``
dispatcher (``commands.main`` up to ``run``) and imports the modules its ``run`` imports, then lists which
heavy modules ended up in ``sys.modules``. The router, the bridge and the recorder need none of numba,
scipy or matplotlib (before: every process imported every room to build the parser, 250 MB each).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO_ROOT

HEAVY = ("numba", "scipy", "matplotlib")

PROBE = """
import json, sys, importlib
import commands
argv = json.loads(sys.argv[1])
parser = commands.build_parser(only=commands._named_command(argv))
args = parser.parse_args(argv)
for name in json.loads(sys.argv[2]):
    importlib.import_module(name)
print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))
"""

ENTRY_POINTS = {
    "router": (["router", "--listen", "tcp/127.0.0.1:7447"], ["blimp.router_cli", "blimp.zenoh_session"]),
    "bridge": (["bridge", "--mavlink", "udpin:127.0.0.1:14550"], ["bridge.cli", "bridge.process"]),
    "recorder": (["log", "record", "--out", "x.mcap"], ["gcs.log_cli", "gcs.recorder"]),
}


def _top_level_modules(argv: list[str], modules: list[str]) -> set[str]:
    res = subprocess.run([sys.executable, "-c", PROBE, json.dumps(argv), json.dumps(modules)],
                         capture_output=True, text=True, timeout=60, cwd=REPO_ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    return set(json.loads(res.stdout.splitlines()[-1]))


@pytest.mark.parametrize("process", sorted(ENTRY_POINTS))
def test_entry_point_imports_no_heavy_module(process: str) -> None:
    argv, modules = ENTRY_POINTS[process]
    loaded = _top_level_modules(argv, modules)
    assert not loaded & set(HEAVY), f"{process} imports {sorted(loaded & set(HEAVY))}"


def test_the_probe_sees_a_heavy_import() -> None:
    """The same probe with a module that imports scipy does list it: the check can fail."""
    loaded = _top_level_modules(ENTRY_POINTS["router"][0], ["blimp.router_cli", "scipy.linalg"])
    assert "scipy" in loaded and not loaded & {"numba", "matplotlib"}


def test_dispatcher_names_the_command() -> None:
    import commands

    assert commands._named_command(["-v", "router", "--listen", "x"]) == "router"
    assert commands._named_command(["--help"]) is None
    assert commands._named_command(["no-such-command"]) is None
    assert commands._named_command(["-vv", "log", "record"]) == "log"
    parser = commands.build_parser(only="router")
    assert parser.parse_args(["router", "--listen", "tcp/127.0.0.1:1"]).command == "router"


STATION_PROBE = """
import json, sys
import commands
from blimp import figure_cache
from gcs.cli import build_config
from gcs.station import make_station
args = commands.build_parser(only="gcs").parse_args(["gcs", "--controller", "pid", "--controllers", "pid"])
figure_cache.enable(figure_cache.default_dir())  # as gcs.cli.run does
make_station(build_config(args))
print(json.dumps(sorted(sys.modules)))
"""


def test_a_pid_station_with_its_figures_cached_needs_no_solver_and_no_mpc(tmp_path: Path) -> None:
    """``blimp gcs --controllers pid`` builds its station (hover trim, holdable-wind scan, the PID and its
    review) without scipy's solvers or the MPC's modules once the figure cache holds its trims: the first
    start solves and stores them, the second reads them back. (numba itself imports the top-level scipy
    package, and scipy.linalg once a kernel that uses LAPACK loads: not checked here.)"""
    import os

    env = dict(os.environ, BLIMP_CACHE_DIR=str(tmp_path))
    loaded = []
    for _ in range(2):
        res = subprocess.run([sys.executable, "-c", STATION_PROBE], capture_output=True, text=True, timeout=120,
                             cwd=REPO_ROOT, env=env)
        assert res.returncode == 0, res.stderr[-2000:]
        loaded.append(set(json.loads(res.stdout.splitlines()[-1])))
    cold, warm = loaded
    assert "scipy.optimize" in cold  # the probe can fail: the first start solves its trims
    lean = {"scipy.optimize", "scipy.linalg", "controllers.mpc", "controllers.smc", "osqp", "cvxpy", "matplotlib"}
    assert not warm & lean, f"a warm pid station imports {sorted(warm & lean)}"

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

"""The stack room's launcher: readiness deadlines, stop escalation, free ports, and children that die with
their parent (``PR_SET_PDEATHSIG``), down to the grandchildren of ``blimp demo`` and ``blimp bench soak``.

How the tests find the children of a SIGKILLed process: before the kill, :func:`stack.launcher.descendants`
walks ``/proc/*/stat`` (parent PIDs; this kernel has no ``/proc/PID/task/*/children``) from its PID and records
every descendant with its start time; after the kill, :func:`stack.launcher.still_running` must come back empty
within a deadline (a PID reused by another process, or a zombie nobody reaps, counts as gone).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import blimp_command, wait_for

from stack.launcher import (
    Child,
    ChildNotReadyError,
    Launcher,
    death_signal_supported,
    descendants,
    free_port,
    still_running,
    tcp_port_open,
)

needs_pdeathsig = pytest.mark.skipif(not death_signal_supported(), reason="PR_SET_PDEATHSIG is Linux only")

PY = sys.executable


def test_free_port_is_bindable_on_loopback() -> None:
    for kind, sock_type in (("tcp", socket.SOCK_STREAM), ("udp", socket.SOCK_DGRAM)):
        port = free_port(kind)
        assert 1024 <= port <= 65535
        with socket.socket(socket.AF_INET, sock_type) as s:
            s.bind(("127.0.0.1", port))
    with pytest.raises(ValueError, match="kind"):
        free_port("sctp")


def test_ready_line_then_clean_stop(tmp_path: Path) -> None:
    with Launcher(tmp_path) as launcher:
        child = launcher.start("echo", [PY, "-c", "import time; print('warming'); print('echo ready'); "
                                        "time.sleep(60)"], ready="echo ready", timeout_s=30)
        assert child.alive() and child.log_path == tmp_path / "echo.log"
        again = launcher.child("echo", [PY, "-c", "pass"])
        assert again.log_path == tmp_path / "echo-2.log"  # a name used again gets its own log
    assert child.returncode == -signal.SIGTERM  # stopped by the context manager, by PID


def test_ready_deadline_names_the_child_and_shows_its_log_tail(tmp_path: Path) -> None:
    with Launcher(tmp_path) as launcher:
        t0 = time.monotonic()
        with pytest.raises(ChildNotReadyError) as err:
            launcher.start("sleepy", [PY, "-c", "import time; print('still thinking', flush=True); time.sleep(60)"],
                           ready="never printed", timeout_s=1.0)
        assert time.monotonic() - t0 < 10.0
        msg = str(err.value)
        assert msg.startswith("sleepy (pid ") and "not ready" in msg and "after 1 s" in msg
        assert "still thinking" in msg and str(tmp_path / "sleepy.log") in msg
        assert err.value.child.alive()  # the caller decides; the launcher stops it on the way out
    assert err.value.child.exited()


def test_exit_before_ready_is_reported_with_its_code(tmp_path: Path) -> None:
    with Launcher(tmp_path) as launcher, pytest.raises(ChildNotReadyError, match=r"exited with 3 .*\n.*boom"):
        launcher.start("crash", [PY, "-c", "import sys; print('boom'); sys.exit(3)"], ready="ready", timeout_s=30)


def test_port_readiness(tmp_path: Path) -> None:
    port = free_port("tcp")
    server = ("import socket, sys, time; s = socket.socket(); s.bind(('127.0.0.1', int(sys.argv[1]))); "
              "time.sleep(0.5); s.listen(); time.sleep(60)")
    with Launcher(tmp_path) as launcher:
        child = launcher.start("server", [PY, "-c", server, str(port)], ready=tcp_port_open(port), timeout_s=30)
        assert child.alive()


def test_stop_escalates_to_sigkill_and_reaps(tmp_path: Path) -> None:
    stubborn = ("import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                "signal.signal(signal.SIGINT, signal.SIG_IGN); print('ignoring', flush=True); time.sleep(60)")
    launcher = Launcher(tmp_path)
    child = launcher.start("stubborn", [PY, "-c", stubborn], ready="ignoring", timeout_s=30)
    t0 = time.monotonic()
    codes = launcher.stop_all(grace_s=0.5)
    assert codes == {"stubborn": -signal.SIGKILL}
    assert 0.4 < time.monotonic() - t0 < 10.0
    assert child.pid is not None and _gone(child.pid)  # reaped: no zombie left
    assert child.stop() == -signal.SIGKILL  # idempotent


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_stop_all_is_reverse_start_order(tmp_path: Path) -> None:
    order = tmp_path / "order.txt"
    prog = ("import signal, sys, time\n"
            "def bye(*_):\n"
            "    open(sys.argv[2], 'a').write(sys.argv[1] + '\\n'); sys.exit(0)\n"
            "signal.signal(signal.SIGTERM, bye); print('up', flush=True); time.sleep(60)\n")
    with Launcher(tmp_path) as launcher:
        for name in ("router", "emulator", "gcs"):
            launcher.start(name, [PY, "-c", prog, name, str(order)], ready="up", timeout_s=30)
    assert order.read_text().split() == ["gcs", "emulator", "router"]


@needs_pdeathsig
def test_children_and_grandchildren_die_with_a_sigkilled_parent(tmp_path: Path) -> None:
    """A launcher process that starts a child that itself launches a grandchild: SIGKILL the top one, both die."""
    inner = ("import sys, time; from stack.launcher import Launcher\n"
             "with Launcher(sys.argv[1]) as l:\n"
             "    l.start('grandchild', [sys.executable, '-c', 'import time; print(\"gc up\", flush=True); "
             "time.sleep(120)'], ready='gc up', timeout_s=60)\n"
             "    print('inner up', flush=True); time.sleep(120)\n")
    outer = ("import sys, time; from stack.launcher import Launcher\n"
             "l = Launcher(sys.argv[1])\n"
             "l.start('child', [sys.executable, '-c', sys.argv[2], sys.argv[1]], ready='inner up', timeout_s=60)\n"
             "print('outer up', flush=True); time.sleep(120)\n")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    with Launcher(tmp_path) as launcher:
        top = launcher.start("outer", [PY, "-c", outer, str(tmp_path), inner], ready="outer up", timeout_s=60,
                             env=env)
        assert top.pid is not None
        tree = descendants(top.pid)
        assert len(tree) == 2, tree
        os.kill(top.pid, signal.SIGKILL)
        assert top.wait(10) == -signal.SIGKILL
        wait_for(lambda: not still_running(tree), 10.0, f"the children of the killed launcher to die: {tree}")


def _has_descendants(n: int) -> Callable[[Child], bool]:
    def ready(child: Child) -> bool:
        return child.pid is not None and len(descendants(child.pid)) >= n

    ready.__name__ = f"{n} processes under it"
    return ready


def _kill_and_check(proc: subprocess.Popen[bytes], tree: dict[int, int], timeout_s: float = 30.0) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    wait_for(lambda: not still_running(tree), timeout_s,
             f"every child of {proc.args!r} to die after its SIGKILL (left: {still_running(tree)})", poll_s=0.1)


@pytest.mark.e2e
@needs_pdeathsig
def test_sigkilled_demo_leaves_nothing_running(tmp_path: Path) -> None:
    """The issue's acceptance test: ``blimp demo --headless`` SIGKILLed once its stack is up; none of its
    children (router, recorder, emulator, bridge, gcs) nor anything under them is left running."""
    with Launcher(tmp_path) as launcher:
        demo = launcher.start("demo", [*blimp_command(), "demo", "--headless", "--scenario", "two_targets",
                                       "--log-dir", str(tmp_path / "demo")], ready="flying mission", timeout_s=240)
        assert demo.pid is not None and demo.proc is not None
        printed = {int(pid) for pid in re.findall(r"^\w+\s+pid\s+(\d+)\s+log ", demo.text(), re.M)}
        tree = descendants(demo.pid)
        assert len(printed) == 5 and printed <= set(tree), (printed, tree)
        _kill_and_check(demo.proc, tree)


@pytest.mark.e2e
@needs_pdeathsig
def test_sigkilled_soak_bench_leaves_nothing_running(tmp_path: Path) -> None:
    """``blimp bench soak`` SIGKILLed mid-run (its five processes up, the emulator in lockstep): nothing left."""
    with Launcher(tmp_path) as launcher:
        bench = launcher.start("soak", [*blimp_command(), "bench", "soak", "--sim-seconds", "600", "--out",
                                        str(tmp_path / "soak.json")], ready=_has_descendants(5), timeout_s=300)
        assert bench.pid is not None and bench.proc is not None
        tree = descendants(bench.pid)
        assert len(tree) >= 5, tree
        _kill_and_check(bench.proc, tree)

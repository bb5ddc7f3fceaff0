"""Shared fixtures: free ports on 127.0.0.1, processes that are always killed, waiting with deadlines."""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, TypeVar

import pytest

from stack.launcher import Child, ChildNotReadyError, Launcher, free_port, stop_process

T = TypeVar("T")
REPO_ROOT = Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody is bound to right now."""
    return free_port("udp")


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nobody listens on right now."""
    return free_port("tcp")


def wait_for(condition: Callable[[], T], timeout_s: float, what: str = "condition", poll_s: float = 0.01) -> T:
    """Call ``condition`` until it returns something truthy (returned) or the deadline passes (AssertionError)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


def blimp_command() -> list[str]:
    """The ``blimp`` console entry point of this environment (``stack.launcher.blimp_argv``)."""
    from stack.launcher import blimp_argv

    return blimp_argv()


class Processes:
    """Starts subprocesses with logs in a temp dir through a :class:`stack.launcher.Launcher` (so each one also
    dies with the test process: ``PR_SET_PDEATHSIG``); :meth:`kill_all` ends each one by its PID, the last
    started first."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.launcher = Launcher(log_dir, stop_grace_s=5.0)
        self.procs: list[tuple[subprocess.Popen[bytes], Path]] = []
        self.children: dict[int, Child] = {}

    def start(self, argv: Sequence[str], name: str = "proc", env: dict[str, str] | None = None,
              **kwargs: Any) -> subprocess.Popen[bytes]:
        log_path = self.log_dir / f"{name}-{len(self.procs)}.log"
        child = self.launcher.start(name, list(argv), wait=False, env=env, cwd=kwargs.pop("cwd", REPO_ROOT),
                                    log_path=log_path)
        if kwargs:
            raise TypeError(f"Processes.start: unexpected arguments {sorted(kwargs)}")
        assert child.proc is not None
        self.procs.append((child.proc, log_path))
        self.children[child.proc.pid] = child
        return child.proc

    def ready(self, proc: subprocess.Popen[bytes], text: str, what: str, timeout_s: float = 120.0) -> None:
        """Wait until ``text`` is in the log of ``proc`` (:meth:`stack.launcher.Child.wait_ready`: raises
        ``ChildNotReadyError`` with ``what`` and the tail of its log if it exits first or after ``timeout_s``)."""
        try:
            self.children[proc.pid].wait_ready(timeout_s, ready=text)
        except ChildNotReadyError as exc:
            raise ChildNotReadyError(exc.child, f"({what}) {exc.why}") from None

    def log_text(self, proc: subprocess.Popen[bytes]) -> str:
        for p, path in self.procs:
            if p is proc:
                return path.read_text(errors="replace")
        raise KeyError(proc)

    @staticmethod
    def stop(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> int:
        """SIGTERM by PID, then SIGKILL if it does not exit within ``timeout_s``; return the exit code."""
        return stop_process(proc, grace_s=timeout_s)

    def kill_all(self) -> None:
        self.launcher.stop_all()


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[Processes]:
    """Start subprocesses with ``processes.start(argv)``; every one is killed by PID at teardown."""
    procs = Processes(tmp_path)
    try:
        yield procs
    finally:
        procs.kill_all()


@pytest.fixture
def udp_port() -> int:
    return free_udp_port()


@pytest.fixture
def tcp_port() -> int:
    return free_tcp_port()


@pytest.fixture(scope="session", autouse=True)
def warm_compiled_kernels() -> None:
    """Compile the numba kernels once, into the on-disk cache, before any subprocess needs them.

    A fresh clone has no cache; without this the first emulator process would spend ~10 s, and the first
    ground station (every controller, its design review, the estimators) much longer on a loaded machine,
    compiling inside some test's readiness deadline (seen in a fresh-clone CI run: "gcs not ready after 60 s").
    """
    from stack.warm import warm_compiled_kernels as warm  # the same warm-up as the image build (blimp warm)

    warm()


# ------------------------------------------------------------------------------------------------
# Third-party peers: announced when missing, and required in CI


def missing_peers() -> dict[str, str]:
    """Peer -> why it is missing, for the peers some tests need (Chromium for the dashboard, MAVProxy)."""
    from web_browser import have_browser

    missing: dict[str, str] = {}
    why = have_browser()
    if why:
        missing["chromium"] = f"{why}: the dashboard's browser tests are skipped"
    mavproxy = Path(os.environ.get("BLIMP_MAVPROXY", "/tmp/mavproxy-venv/bin/mavproxy.py"))
    if not mavproxy.exists():
        missing["mavproxy"] = (f"MAVProxy not at {mavproxy} (python3 -m venv /tmp/mavproxy-venv && "
                               "/tmp/mavproxy-venv/bin/pip install MAVProxy): its signing tests are skipped")
    return missing


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def pytest_sessionstart(session: pytest.Session) -> None:
    missing = missing_peers()
    if missing and _in_ci():
        raise pytest.UsageError("CI=true and a required test peer is missing (a skip would hide it):\n  "
                                + "\n  ".join(f"{k}: {v}" for k, v in missing.items()))


def pytest_report_header(config: pytest.Config) -> list[str]:
    missing = missing_peers()
    if not missing:
        return ["test peers: chromium and MAVProxy present"]
    return [f"MISSING TEST PEER {k}: {v}" for k, v in missing.items()]


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    for k, v in missing_peers().items():
        terminalreporter.write_line(f"MISSING TEST PEER {k}: {v}", yellow=True, bold=True)

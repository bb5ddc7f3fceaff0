"""Child processes of the stack: start one, wait until it is ready, stop it by its PID, and never leave one behind.

The one launcher of the demo, the benchmarks and the end-to-end tests (docs/architecture.md, "The stack room"):

* :class:`Child` is one process: its argv, its environment (``PYTHONUNBUFFERED=1`` added) and its combined
  stdout/stderr captured in a log file. :meth:`Child.wait_ready` polls a readiness predicate (a text in its log,
  :func:`log_contains`; a TCP port that accepts, :func:`tcp_port_open`; or any callable) until a deadline, and
  raises :class:`ChildNotReadyError` naming the child with the tail of its log when it exits first or the deadline
  passes. :meth:`Child.stop` signals it by PID (SIGTERM by default; SIGINT on request), waits a grace period,
  then SIGKILLs it, and always reaps it.
* :class:`Launcher` starts children into one log directory, and as a context manager stops every one it
  started, in reverse start order (the router last), whatever happened.
* Children die with their parent: on Linux every child is started with ``PR_SET_PDEATHSIG`` (SIGKILL by
  default, :data:`DEATH_SIGNAL`), so a launcher process that is SIGKILLed (or crashes) takes its children with
  it instead of leaving an emulator flying and a router listening for good. Each level of the process tree does
  this for its own children (``blimp demo`` and the benches start theirs through this module), so grandchildren
  are covered. The orderly way out stays :meth:`Launcher.stop_all` (SIGTERM, grace, SIGKILL); the death signal
  is the last resort of a parent that could not run it, and nobody is left to escalate after it, hence SIGKILL.

  PDEATHSIG is delivered when the *thread* that forked the child exits, not the process: start children from
  a thread that lives as long as they should (the main thread; never a short-lived worker thread). A child
  that finds its parent already gone right after the fork (the parent died before ``prctl``) exits at once.
  PDEATHSIG survives ``execve`` (not of a set-uid program) and ``setsid``. Elsewhere than Linux there is no
  death signal: children are stopped only by :meth:`Launcher.stop_all`.
* :func:`free_port` picks a free port on 127.0.0.1; :func:`descendants` lists the process tree under a PID
  (from ``/proc``) for the tests that check nothing is left.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, TypeAlias

log = logging.getLogger(__name__)

READY_TIMEOUT_S = 120.0
"""Default readiness deadline: generous, a cold ground station compiles its kernels on a loaded 2-core box."""
STOP_GRACE_S = 8.0
"""Default time a child gets to exit after SIGTERM/SIGINT before it is SIGKILLed."""
PR_SET_PDEATHSIG = 1
DEATH_SIGNAL = signal.SIGKILL
"""The default death signal. Not SIGTERM: a graceful shutdown is not sure to end once the parent that would
escalate is gone (``blimp router`` can block in zenoh's ``session.close()`` when its clients get SIGTERM at
the same moment; see docs/architecture.md, "Stack"). The price: a recorder killed so leaves its MCAP without the summary
section (``blimp log salvage`` recovers it; it flushes every second)."""

Ready: TypeAlias = "str | Callable[[Child], bool] | None"
"""A readiness predicate: a text that appears in the child's log, a callable of the child, or None (started
is ready)."""


def blimp_argv() -> list[str]:
    """How to start ``blimp`` as a subprocess of this environment: its console script beside the running
    interpreter, else the one on PATH, else ``python -m commands``."""
    exe = Path(sys.executable).with_name("blimp")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("blimp")
    return [found] if found else [sys.executable, "-m", "commands"]


def free_port(kind: str = "tcp") -> int:
    """A ``"tcp"`` or ``"udp"`` port on 127.0.0.1 that nobody is bound to right now (the kernel's pick)."""
    if kind not in ("tcp", "udp"):
        raise ValueError(f"free_port: kind must be 'tcp' or 'udp', not {kind!r}")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ----------------------------------------------------------------------------------------------
# the death signal


def _load_prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None
    prctl = libc.prctl
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    return prctl


_PRCTL = _load_prctl()  # resolved once, before any fork: the child only calls it


def death_signal_supported() -> bool:
    """Whether children can be given a death signal here (Linux with a loadable libc)."""
    return _PRCTL is not None


def _die_with_parent(sig: int, parent_pid: int) -> Callable[[], None]:
    """The ``preexec_fn`` that runs in the forked child before ``execve``: ask the kernel for ``sig`` when the
    forking thread exits, and exit now if the parent is already gone (it died between fork and prctl)."""
    prctl = _PRCTL
    assert prctl is not None

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, sig, 0, 0, 0)
        if os.getppid() != parent_pid:
            os._exit(128 + sig)

    return preexec


# ----------------------------------------------------------------------------------------------
# readiness predicates


def log_contains(text: str) -> Callable[[Child], bool]:
    """Ready once ``text`` appears in the child's log (its readiness line)."""
    def ready(child: Child) -> bool:
        return text in child.text()

    ready.__name__ = f"log line {text!r}"
    return ready


def tcp_port_open(port: int, host: str = "127.0.0.1") -> Callable[[Child], bool]:
    """Ready once ``host:port`` accepts a TCP connection."""
    def ready(child: Child) -> bool:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            return False

    ready.__name__ = f"TCP port {host}:{port} open"
    return ready


def _predicate(ready: Ready) -> Callable[[Child], bool] | None:
    return log_contains(ready) if isinstance(ready, str) else ready


class ChildNotReadyError(RuntimeError):
    """A child exited before it was ready, or was not ready by its deadline; the message names it and ends
    with the tail of its log."""

    def __init__(self, child: Child, why: str) -> None:
        self.child = child
        self.why = why
        tail = child.tail()
        super().__init__(f"{child.name} (pid {child.pid}) {why}; the end of its log {child.log_path}:\n{tail}")


# ----------------------------------------------------------------------------------------------
# one child


class Child:
    """One process of the stack: started by :meth:`start`, its output in ``log_path``, stopped by its PID."""

    def __init__(self, name: str, argv: Sequence[str], log_path: Path, ready: Ready = None,
                 env: Mapping[str, str] | None = None, cwd: str | os.PathLike[str] | None = None,
                 new_session: bool = False, death_signal: int | None = DEATH_SIGNAL) -> None:
        self.name = name
        self.argv = [str(a) for a in argv]
        self.log_path = Path(log_path)
        self.ready = _predicate(ready)
        self.env = dict(env or {})
        self.cwd = cwd
        self.new_session = new_session
        """Own session and process group (Ctrl-C at the terminal reaches only the launcher, which stops the
        children in order); :meth:`stop` then signals the whole group."""
        self.death_signal = death_signal
        """Signal the child gets when the thread that started it exits (None: none; Linux only)."""
        self.proc: subprocess.Popen[bytes] | None = None
        self._log_file: IO[bytes] | None = None

    def __repr__(self) -> str:
        return f"Child({self.name!r}, pid={self.pid}, returncode={self.returncode})"

    # -- lifecycle

    def start(self) -> Child:
        """Start the process (stdin from /dev/null, stdout and stderr into the log); return self."""
        if self.proc is not None:
            raise RuntimeError(f"{self.name} already started (pid {self.proc.pid})")
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log_file = self.log_path.open("wb")
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **self.env}
        preexec = (_die_with_parent(int(self.death_signal), os.getpid())
                   if self.death_signal is not None and death_signal_supported() else None)
        try:
            self.proc = subprocess.Popen(self.argv, stdout=self._log_file, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, env=env, cwd=self.cwd,
                                         start_new_session=self.new_session, preexec_fn=preexec)
        except BaseException:
            self._log_file.close()
            self._log_file = None
            raise
        log.debug("started %s (pid %d): %s", self.name, self.proc.pid, " ".join(self.argv))
        return self

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def alive(self) -> bool:
        """Started and not exited."""
        return self.proc is not None and self.proc.poll() is None

    def exited(self) -> bool:
        """Started and exited (reaped)."""
        return self.proc is not None and self.proc.poll() is not None

    def wait(self, timeout_s: float | None = None) -> int:
        """Wait for it to exit on its own; its exit code (``subprocess.TimeoutExpired`` after ``timeout_s``)."""
        assert self.proc is not None, f"{self.name} not started"
        return self.proc.wait(timeout=timeout_s)

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S, ready: Ready = None,
                   abort: Callable[[], bool] | None = None, poll_s: float = 0.05) -> Child:
        """Poll ``ready`` (default: the child's own predicate) until true; raise :class:`ChildNotReadyError` if the
        child exits first, the deadline passes or ``abort()`` turns true (e.g. the launcher was told to stop)."""
        assert self.proc is not None, f"{self.name} not started"
        pred = _predicate(ready) or self.ready
        deadline = time.monotonic() + timeout_s
        what = getattr(pred, "__name__", "ready") if pred is not None else "started"
        while True:
            if pred is None or pred(self):
                return self
            if self.proc.poll() is not None:
                raise ChildNotReadyError(self, f"exited with {self.proc.returncode} before it was ready ({what})")
            if abort is not None and abort():
                raise ChildNotReadyError(self, f"not ready ({what}) when told to stop")
            if time.monotonic() >= deadline:
                raise ChildNotReadyError(self, f"not ready ({what}) after {timeout_s:g} s")
            time.sleep(poll_s)

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` by PID (to its process group when it has its own session); no-op once it has exited."""
        if self.proc is None or self.proc.poll() is not None:
            return
        try:
            if self.new_session:
                os.killpg(self.proc.pid, sig)
            else:
                os.kill(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, grace_s: float = STOP_GRACE_S, sig: int = signal.SIGTERM) -> int | None:
        """Signal it (``sig``, SIGTERM by default), SIGKILL it after ``grace_s``, reap it, close its log; its exit
        code (None if it was never started). Idempotent."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.send_signal(sig)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                log.warning("%s (pid %d) still running %.0f s after signal %d: killing it", self.name,
                            self.proc.pid, grace_s, sig)
                self.send_signal(signal.SIGKILL)
                self.proc.wait()
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        return self.proc.returncode

    # -- its output

    def text(self) -> str:
        """Everything it has written so far."""
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, chars: int = 3000) -> str:
        """The last ``chars`` characters of its log."""
        return self.text()[-chars:]


# ----------------------------------------------------------------------------------------------
# many children


class Launcher:
    """Starts children with their logs in ``log_dir``; :meth:`stop_all` (and leaving the ``with`` block) stops
    every one it started, in reverse start order.

    ``env`` is added to every child's environment; ``new_session`` and ``death_signal`` are the defaults of
    :class:`Child`. Log files are ``NAME.log`` (``NAME-2.log``, ... for a name used again).
    """

    def __init__(self, log_dir: str | os.PathLike[str], env: Mapping[str, str] | None = None,
                 new_session: bool = False, death_signal: int | None = DEATH_SIGNAL,
                 ready_timeout_s: float = READY_TIMEOUT_S, stop_grace_s: float = STOP_GRACE_S) -> None:
        self.log_dir = Path(log_dir)
        self.env = dict(env or {})
        self.new_session = new_session
        self.death_signal = death_signal
        self.ready_timeout_s = ready_timeout_s
        self.stop_grace_s = stop_grace_s
        self.children: list[Child] = []

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop_all()

    def child(self, name: str, argv: Sequence[str], ready: Ready = None, env: Mapping[str, str] | None = None,
              cwd: str | os.PathLike[str] | None = None, log_path: str | os.PathLike[str] | None = None) -> Child:
        """A child of this launcher, not yet started (its log path reserved)."""
        child = Child(name, argv, Path(log_path) if log_path is not None else self._log_path(name), ready=ready,
                      env={**self.env, **(env or {})}, cwd=cwd, new_session=self.new_session,
                      death_signal=self.death_signal)
        self.children.append(child)
        return child

    def start(self, name: str, argv: Sequence[str], ready: Ready = None, wait: bool = True,
              timeout_s: float | None = None, env: Mapping[str, str] | None = None,
              cwd: str | os.PathLike[str] | None = None, log_path: str | os.PathLike[str] | None = None,
              abort: Callable[[], bool] | None = None) -> Child:
        """Start a child; with ``wait`` (default) wait until ``ready`` (:meth:`Child.wait_ready`)."""
        child = self.child(name, argv, ready=ready, env=env, cwd=cwd, log_path=log_path).start()
        if wait:
            child.wait_ready(self.ready_timeout_s if timeout_s is None else timeout_s, abort=abort)
        return child

    def exited(self) -> list[Child]:
        """The children that were started and have exited."""
        return [c for c in self.children if c.exited()]

    def stop_all(self, grace_s: float | None = None) -> dict[str, int | None]:
        """Stop every child, the last started first; exit codes by name (a name used again: its last child).
        Every child is reached even if stopping one raises."""
        codes: dict[str, int | None] = {}
        for child in reversed(self.children):
            try:
                codes[child.name] = child.stop(self.stop_grace_s if grace_s is None else grace_s)
            except Exception:  # teardown must reach every child
                log.exception("stopping %s", child.name)
                child.send_signal(signal.SIGKILL)
        return codes

    def _log_path(self, name: str) -> Path:
        used = {c.log_path for c in self.children}
        path, k = self.log_dir / f"{name}.log", 1
        while path in used:
            k += 1
            path = self.log_dir / f"{name}-{k}.log"
        return path


def stop_process(proc: subprocess.Popen[bytes], grace_s: float = STOP_GRACE_S, sig: int = signal.SIGTERM) -> int:
    """Stop a bare ``Popen`` by its PID as :meth:`Child.stop` does: ``sig``, SIGKILL after ``grace_s``, reap."""
    if proc.poll() is None:
        try:
            os.kill(proc.pid, sig)
            return proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return proc.wait()


# ----------------------------------------------------------------------------------------------
# the process tree, from /proc


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, start time in clock ticks) of ``pid`` from ``/proc/PID/stat``; None if it is gone."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    fields = raw[raw.rindex(")") + 2:].split()  # after "pid (comm) "; comm may hold spaces and parentheses
    return fields[0], int(fields[1]), int(fields[19])


def descendants(pid: int) -> dict[int, int]:
    """Every live process under ``pid`` (children, grandchildren, ...), as PID -> start time (clock ticks since
    boot, to tell a PID reused later from the same process). Scans ``/proc/*/stat`` (no CONFIG_PROC_CHILDREN
    needed); Linux only."""
    parents: dict[int, list[tuple[int, int]]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            st = _stat(int(entry.name))
            if st is not None and st[0] != "Z":
                parents.setdefault(st[1], []).append((int(entry.name), st[2]))
    out: dict[int, int] = {}
    todo = [pid]
    while todo:
        for child, start in parents.get(todo.pop(), []):
            if child not in out:
                out[child] = start
                todo.append(child)
    return out


def still_running(processes: Mapping[int, int]) -> list[int]:
    """The PIDs of ``processes`` (PID -> start time, as from :func:`descendants`) still running: same start time,
    not a zombie (an orphan nobody reaps has exited all the same)."""
    left = []
    for pid, start in processes.items():
        st = _stat(pid)
        if st is not None and st[2] == start and st[0] != "Z":
            left.append(pid)
    return left

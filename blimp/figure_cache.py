"""An on-disk cache of per-airframe figures (trims), off unless a process turns it on.

A ground station computes the same figures from the same airframe at every start: the hover trim of the
PID, the head-wind trims of :func:`gcs.envelope.holdable_wind_m_s`, the MPC's operating points. Each is a
``scipy.optimize.least_squares`` solve; together they cost seconds and, for a station of PID alone, the
only reason to import scipy (about 35 MB of RSS: issue 15, memory). With the cache on, a trim is solved
once per airframe and machine and read back afterwards, bit for bit (floats are stored as JSON, whose
``repr`` round-trips exactly), the way numba's cache keeps compiled kernels.

* Off by default: library code, the tests, the lab's campaigns (thousands of perturbed airframes) never
  write here. A process turns it on with :func:`enable` (``blimp gcs`` and ``blimp warm`` do, with
  :func:`default_dir`).
* Keyed by everything the result depends on: the inputs, serialised exactly, and a fingerprint of the code
  (the sources of the model and the trim, and the numpy and scipy versions). A change of any of them is a
  miss, never a stale figure.
* A missing, unreadable or corrupt entry is a miss (the figure is computed again and rewritten); an
  unwritable directory only means nothing is stored. Entries are written atomically (temporary file, rename).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

_SOURCES = ("model.py", "linearize.py", "params.py", "frames.py")
"""The kernel's sources a trim depends on (beside this module): their bytes are in every key."""

_directory: Path | None = None


def default_dir() -> Path:
    """``$BLIMP_CACHE_DIR``, else ``$NUMBA_CACHE_DIR/blimp-figures`` (so an image's warmed cache, and a bench's
    fresh one, hold both), else ``$XDG_CACHE_HOME/blimp`` (``~/.cache/blimp``)."""
    if os.environ.get("BLIMP_CACHE_DIR"):
        return Path(os.environ["BLIMP_CACHE_DIR"])
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]) / "blimp-figures"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "blimp"


def enable(directory: str | os.PathLike[str] | None) -> None:
    """Use ``directory`` for the figures of this process from now on (None: off again)."""
    global _directory
    _directory = None if directory is None else Path(directory)


def directory() -> Path | None:
    """The directory in use, or None when the cache is off."""
    return _directory


@functools.cache
def code_fingerprint() -> str:
    """A digest of the sources the figures depend on and of the numerical libraries' versions."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in _SOURCES:
        h.update(name.encode())
        h.update((here / name).read_bytes())
    for package in ("numpy", "scipy"):
        try:
            h.update(f"{package}={version(package)}".encode())
        except PackageNotFoundError:
            h.update(f"{package}=none".encode())
    return h.hexdigest()


def key(kind: str, inputs: Any) -> str:
    """The entry name of a ``kind`` figure of ``inputs`` (JSON-serialisable: floats, strings, lists)."""
    text = json.dumps([kind, code_fingerprint(), inputs], sort_keys=True, allow_nan=True)
    return f"{kind}-{hashlib.sha256(text.encode()).hexdigest()[:40]}"


def lookup(entry: str) -> dict[str, Any] | None:
    """The stored figure ``entry`` (from :func:`key`), or None: off, absent, unreadable or corrupt."""
    if _directory is None:
        return None
    try:
        value = json.loads((_directory / f"{entry}.json").read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def store(entry: str, value: dict[str, Any]) -> None:
    """Store a figure (no-op when off; a directory that cannot be written is logged, not raised)."""
    if _directory is None:
        return
    path = _directory / f"{entry}.json"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        _directory.mkdir(parents=True, exist_ok=True)
        tmp.write_text(json.dumps(value, allow_nan=True))
        tmp.replace(path)
    except OSError as exc:
        log.debug("figure cache %s not written: %s", path, exc)
        with contextlib.suppress(OSError):
            tmp.unlink()

"""One BLAS thread while a campaign flight flies (``with one_blas_thread(): ...``).

numpy's and scipy's wheels each bundle an OpenBLAS that starts a thread per core and splits the larger
products (the MPC's condensed matrices, its Riccati and trim solves) between them. In a campaign that is
a loss twice over: the pool already runs one flight per core, so those threads only compete with the other
workers' flights (and spin while they wait), and the split depends on the thread count, so the same plan
flown with 2 threads and with 1 (``OPENBLAS_NUM_THREADS=1``, or ``OMP_NUM_THREADS=1`` as a Ray worker sets
it) differs in the last bits of the MPC's arithmetic, which a flight on the edge of control can amplify.
One thread per flight makes a flight's arithmetic the same wherever it flies (the local pool, Ray, an
in-process ``--flight`` re-fly, any core count) and cheaper (the MPC's build about 2x faster on this 2-core
machine, more under load).

The thread count is set through the libraries' own ``openblas_set_num_threads`` (found among the loaded
shared objects, as ``threadpoolctl`` does) and put back afterwards; where there is no OpenBLAS (another
BLAS, another OS) this does nothing.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

_Pair = tuple[Any, Any]
"""(set, get) thread-count functions of one OpenBLAS."""
_SUFFIXES = ("64_", "", "_64_")
_PREFIXES = ("scipy_openblas_", "openblas_")
_lock = threading.Lock()
_libs: list[_Pair] | None = None


def _loaded_openblas() -> list[str]:
    """Paths of the OpenBLAS shared objects loaded in this process (Linux: from /proc/self/maps)."""
    try:
        with open("/proc/self/maps") as f:
            lines = f.read().splitlines()
    except OSError:
        return []
    paths: list[str] = []
    for line in lines:
        parts = line.split(maxsplit=5)
        if len(parts) == 6 and "openblas" in parts[5].rsplit("/", 1)[-1].lower() and parts[5] not in paths:
            paths.append(parts[5])
    return paths


def _functions() -> list[_Pair]:
    """(set, get) thread-count functions of every loaded OpenBLAS (looked up once)."""
    global _libs
    with _lock:
        if _libs is None:
            found = []
            for path in _loaded_openblas():
                try:
                    lib = ctypes.CDLL(path)
                except OSError:
                    continue
                pair = _pair(lib)
                if pair is not None:
                    found.append(pair)
            _libs = found
        return _libs


def _pair(lib: ctypes.CDLL) -> _Pair | None:
    for prefix in _PREFIXES:
        for sfx in _SUFFIXES:
            setter = getattr(lib, f"{prefix}set_num_threads{sfx}", None)
            getter = getattr(lib, f"{prefix}get_num_threads{sfx}", None)
            if setter is not None and getter is not None:
                setter.argtypes, setter.restype = [ctypes.c_int], None
                getter.argtypes, getter.restype = [], ctypes.c_int
                return setter, getter
    return None


def blas_threads() -> list[int]:
    """The thread count of each loaded OpenBLAS (empty: none found)."""
    return [int(get()) for _, get in _functions()]


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with every loaded OpenBLAS on one thread; their counts are put back afterwards."""
    funcs = _functions()
    before = [int(get()) for _, get in funcs]
    for setter, _ in funcs:
        setter(1)
    try:
        yield
    finally:
        for (setter, _), n in zip(funcs, before, strict=True):
            setter(n)

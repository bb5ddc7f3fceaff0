"""The flight log's file helpers: open a path, check it is a regular file, hand the stream to the core.

The only part of :mod:`blimp.flightlog` that touches the file system; it holds no MCAP logic. Errors
name the path: missing, not a regular file, and everything :func:`blimp.flightlog.check_head` finds.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path

from blimp.flightlog.reader import (
    AddViewsResult,
    FlightLogError,
    LogInfo,
    RecordedLog,
    SalvageResult,
    ViewRecord,
    add_views,
    check_head,
    read_log,
    salvage,
    summarize,
)

PathLike = str | os.PathLike[str]


def check_path(path: PathLike) -> int:
    """Size of ``path`` if it is a regular file; else :class:`FlightLogError` (no such file, not a regular file)."""
    p = Path(path)
    if not p.exists():
        raise FlightLogError(f"{p}: no such file")
    if not p.is_file():
        raise FlightLogError(f"{p}: not a regular file")
    return p.stat().st_size


def load_log(path: PathLike, *, check_keys: bool = True) -> RecordedLog:
    """:func:`blimp.flightlog.read_log` of the file at ``path``."""
    size = check_path(path)
    with Path(path).open("rb") as f:
        return read_log(f, size, str(path), check_keys=check_keys)


def read_info(path: PathLike) -> LogInfo:
    """:func:`blimp.flightlog.summarize` of the file at ``path``."""
    size = check_path(path)
    with Path(path).open("rb") as f:
        return summarize(f, size, str(path))


def salvage_file(in_path: PathLike, out_path: PathLike, overwrite: bool = False) -> SalvageResult:
    """:func:`blimp.flightlog.salvage` from file to file. OUT must not exist unless ``overwrite`` (and is
    never IN); it is not created when IN is not an MCAP log at all."""
    src, dst = Path(in_path), Path(out_path)
    size = check_path(src)
    with src.open("rb") as fi:
        check_head(fi, size, str(src))  # a foreign or empty IN is refused before OUT is looked at or created
        same = dst.exists() and dst.resolve() == src.resolve()
        if dst.exists() and (not overwrite or same):
            raise FlightLogError(f"{dst}: exists; choose another output" + ("" if same else " or pass --force"))
        with dst.open("wb") as fo:
            return salvage(fi, fo, size, str(src))


def add_views_file(in_path: PathLike, out_path: PathLike, derive: Callable[[str, bytes, int], Iterable[ViewRecord]],
                   overwrite: bool = False, view: str = "foxglove") -> AddViewsResult:
    """:func:`blimp.flightlog.add_views` from file to file (OUT as for :func:`salvage_file`; removed again when
    IN turns out truncated or damaged)."""
    src, dst = Path(in_path), Path(out_path)
    size = check_path(src)
    with src.open("rb") as fi:
        check_head(fi, size, str(src))
        same = dst.exists() and dst.resolve() == src.resolve()
        if dst.exists() and (not overwrite or same):
            raise FlightLogError(f"{dst}: exists; choose another output" + ("" if same else " or pass --force"))
        try:
            with dst.open("wb") as fo:
                return add_views(fi, fo, derive, size, str(src), view)
        except FlightLogError:
            dst.unlink(missing_ok=True)
            raise

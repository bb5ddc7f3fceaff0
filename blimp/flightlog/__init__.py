"""The flight log: zenoh samples in an MCAP file, byte for byte. Sans-I/O writer, reader, salvage, replay plan.

Built the way ``mcap``'s own Python library is: the writer takes a stream and caller-supplied
timestamps, the readers take a stream, nothing here opens a socket or reads a clock, and every part
is tested by a round trip through ``BytesIO`` (tests/test_flightlog.py). Only :mod:`.files` opens files.

* :class:`FlightLogWriter` (:mod:`.writer`): one JSON-schema channel per zenoh key, replayed samples on
  ``replay=1`` channels, flushes bounded by an interval of the caller's clock.
* :func:`read_log` -> :class:`RecordedLog`, :func:`summarize` / :func:`scan` -> :class:`LogInfo`,
  :func:`iter_records`, :func:`salvage` -> :class:`SalvageResult` (:mod:`.reader`).
* :class:`ReplayPlan`, :class:`ReplayClock`, :func:`apply_command` (:mod:`.plan`).
* :func:`load_log`, :func:`read_info`, :func:`salvage_file` (:mod:`.files`): the same on paths.

Errors are :class:`FlightLogError` (a ``ValueError``) with a text naming the file and what is wrong.
"""

from blimp.flightlog.files import add_views_file, check_path, load_log, read_info, salvage_file
from blimp.flightlog.plan import ReplayClock, ReplayPlan, apply_command, check_speed
from blimp.flightlog.reader import (
    MCAP_MAGIC,
    VIEW_KEY,
    AddViewsResult,
    ChannelInfo,
    FlightLogError,
    LogInfo,
    RecordedLog,
    SalvageResult,
    StreamRead,
    ViewRecord,
    add_views,
    check_head,
    iter_records,
    read_log,
    salvage,
    scan,
    summarize,
)
from blimp.flightlog.writer import (
    LIBRARY,
    MESSAGE_ENCODING,
    RAW_MESSAGE_ENCODING,
    REPLAY_METADATA,
    SCHEMA_ENCODING,
    FlightLogWriter,
    WellKnown,
    WriterStats,
    envelope,
    permissive_schema,
)

__all__ = [
    "LIBRARY", "MCAP_MAGIC", "MESSAGE_ENCODING", "RAW_MESSAGE_ENCODING", "REPLAY_METADATA", "SCHEMA_ENCODING",
    "VIEW_KEY", "AddViewsResult", "ChannelInfo", "FlightLogError", "FlightLogWriter", "LogInfo", "RecordedLog",
    "ReplayClock", "ReplayPlan", "SalvageResult", "StreamRead", "ViewRecord", "WellKnown", "WriterStats", "add_views",
    "add_views_file", "apply_command", "check_head", "check_path", "check_speed", "envelope", "iter_records",
    "load_log", "permissive_schema", "read_info", "read_log", "salvage", "salvage_file", "scan", "summarize",
]

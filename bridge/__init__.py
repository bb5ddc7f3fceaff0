"""The bridge: the only code that owns vehicle links (MAVLink ⇄ zenoh, VICON → zenoh, MCAP replay → zenoh).

* :mod:`bridge.mavlink_bridge` — the sans-I/O core (datagrams and wire messages in and out, link state machine);
* :mod:`bridge.process` — the thin UDP + zenoh loop; :mod:`bridge.cli` — ``blimp bridge``;
* :mod:`bridge.vicon` — VICON DataStream → ``sensor/vicon`` (optional ``pyvicon-datastream``);
* :mod:`bridge.link_check` — ``blimp link-check``, a vehicle's MAVLink link checked on its own (arm, hover, telemetry);
* :mod:`bridge.replay` — MCAP → zenoh, every sample marked as replay; :mod:`studies.bench_bridge` — latency figures.
"""

"""The bridge: the only code that owns vehicle links (MAVLink ⇄ zenoh, VICON → zenoh, MCAP replay → zenoh).

Arrives with the ground-station issue; the MAVLink force-setpoint contract it will speak is already
fixed in ``blimp.vehicle_link`` and spoken by the emulator.
"""

"""The plant emulator: the thesis blimp as a live MAVLink 2 vehicle.

Pure parts: ``sim`` (model + actuators + wind + sensors), ``wind``, ``sensors``; the MAVLink vehicle
``vehicle`` (sans-I/O); I/O: ``process`` (UDP, clocks, zenoh publishing), ``cli``.
"""

"""Shared kernel of the blimp ground station: frames, the airship model and the wire contract.

Everything here is pure (no sockets, clocks or files) and used by every process.
"""
